//! A motion sink: takes the runtime's actions from `<prefix>/motion/actions`, turns each
//! primitive into a velocity command for the motor controller (here printed at 50 Hz; put
//! your controller's call in `send_to_motors`), answers each with a step result (`Done`,
//! `Expired` when its time-to-live ran out first, `Rejected` when it does not decode), and
//! stops the robot by itself when the runtime goes quiet.
//!
//! cargo run --release -p vantage-runtime --example motion_sink -- --prefix vantage

use anyhow::Result;
use clap::Parser;
use iceoryx2::prelude::*;
use std::time::Duration;
use vantage_runtime::adapters::velocity::{Executor, Phase, Speeds, Twist};
use vantage_sim_bridge::wire::*;

#[derive(Parser)]
struct Args {
    #[arg(long, default_value = "vantage")]
    prefix: String,
    #[arg(long, default_value_t = 0.5)]
    linear_mps: f32,
    #[arg(long, default_value_t = 45.0)]
    angular_dps: f32,
    /// Stop after this long (0 = run until killed).
    #[arg(long, default_value_t = 0.0)]
    seconds: f64,
}

fn send_to_motors(t: Twist) {
    println!(
        "cmd_vel linear {:+.3} m/s angular {:+.3} rad/s",
        t.linear_mps, t.angular_rad_s
    );
}

fn main() -> Result<()> {
    let args = Args::parse();
    let names = ServiceNames::with_prefix(&args.prefix);
    let node = vantage_sim_bridge::node::node::<ipc::Service>()?;
    let actions = open_action_service(&node, &names.actions)?
        .subscriber_builder()
        .create()?;
    let results = open_step_result_service(&node, &names.step_results)?
        .publisher_builder()
        .create()?;
    let mut ex = Executor::new(Speeds {
        linear_mps: args.linear_mps,
        angular_rad_s: args.angular_dps.to_radians(),
        ..Speeds::default()
    });
    let start = monotonic_ns();
    let answer = |seq: u64, state: MotionState| -> Result<()> {
        let mut r = StepResult::new(seq, 0, 0);
        r.motion_state = state as u32;
        r.timestamp_ns = monotonic_ns();
        results.send_copy(r)?;
        Ok(())
    };
    loop {
        while let Some(sample) = actions.receive()? {
            let action = *sample.payload();
            if let Some(prev) = ex.action_sequence {
                // pre-empted by a newer action: the old one ends here
                answer(prev, MotionState::Done)?;
            }
            if let Err(e) = ex.start(&action, monotonic_ns()) {
                eprintln!("action {} rejected: {e}", action.sequence);
                answer(action.sequence, MotionState::Rejected)?;
            }
        }
        let running = ex.action_sequence;
        let (twist, phase) = ex.command(monotonic_ns());
        send_to_motors(twist);
        match (phase, running) {
            (Phase::Done, Some(seq)) => answer(seq, MotionState::Done)?,
            (Phase::Expired, Some(seq)) => answer(seq, MotionState::Expired)?,
            _ => {}
        }
        if args.seconds > 0.0 && (monotonic_ns() - start) as f64 > args.seconds * 1e9 {
            send_to_motors(Twist::default());
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

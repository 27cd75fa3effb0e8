//! The Python bridge (`sim-bridge/python`, iceoryx2 from PyPI) against the real onboard
//! loop over `ipc`: a child process serves the stand-in simulator in lock-step; the loop
//! runs a few hundred ticks and checks that every frame's pixels (a watermark in both
//! planes), pose and answered action crossed the language boundary intact. Also runs the
//! Python side's own unit tests in the venv `scripts/install-deps` makes.

use std::collections::HashMap;
use std::process::Command;
use std::time::{Duration, Instant};
use vantage_runtime::agents::RandomPolicy;
use vantage_runtime::clock::SimClock;
use vantage_runtime::config::RewardConfig;
use vantage_runtime::onboard::{LoopSettings, OnboardLoop};
use vantage_sim_bridge::wire::{Primitive, ServiceNames};
use vantage_testkit::{python, root, spawn_python_bridge, unique_prefix, xdg};

#[test]
fn python_unit_tests_pass_in_the_venv() {
    let out = Command::new(python())
        .args(["-m", "unittest", "discover", "-s", "tests"])
        .current_dir(root().join("sim-bridge/python"))
        .env("XDG_RUNTIME_DIR", xdg())
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "python tests failed:\n{log}");
    assert!(log.contains("OK"), "{log}");
    assert!(
        !log.contains("skipped"),
        "iceoryx2 tests were skipped:\n{log}"
    );
}

#[test]
fn the_loop_runs_against_the_python_bridge_over_ipc() {
    let (w, h) = (64u32, 48u32);
    let prefix = unique_prefix("python-bridge");
    let names = ServiceNames::with_prefix(&prefix);
    let _child = spawn_python_bridge(
        &prefix,
        &[
            "--lock-step",
            "--watermark",
            "--width",
            "64",
            "--height",
            "48",
            "--seed",
            "4",
            "--max-seconds",
            "120",
        ],
    );
    let reward = RewardConfig {
        mix: "novelty".into(),
        ..RewardConfig::default()
    };
    let mut lp = OnboardLoop::<iceoryx2::prelude::ipc::Service>::new(
        &names,
        Box::new(RandomPolicy::new(11)),
        reward.make_scorer().unwrap(),
        LoopSettings::lock_step(w, h),
    )
    .unwrap();
    lp.start_lock_step().unwrap();
    let mut clock = SimClock::default();
    let mut sent: HashMap<u64, Primitive> = HashMap::new();
    let mut last: Option<(u64, vantage_sim_bridge::wire::Pose)> = None;
    let (mut checked, mut turns, mut forwards, mut blocked) = (0, 0, 0, 0);
    let mut failures: Vec<String> = Vec::new();
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs(90);
    while checked < 300 && Instant::now() < deadline {
        let sent_now = &sent;
        let out = lp
            .tick(&clock, |frame, _score| {
                let hd = frame.header;
                let seq = u64::from_le_bytes(frame.rgb[..8].try_into().unwrap());
                if seq != hd.sequence {
                    failures.push(format!("colour watermark {seq} in frame {}", hd.sequence));
                }
                let d0 = frame.depth_mm.expect("depth plane")[0];
                if d0 as u64 != 1 + hd.sequence % 60000 {
                    failures.push(format!("depth watermark {d0} in frame {}", hd.sequence));
                }
                let pose = hd.world_from_camera;
                if let (Some((prev_seq, prev)), Some(p)) = (last, sent_now.get(&hd.answers_action))
                {
                    if prev_seq + 1 == hd.sequence {
                        let (t0, t1) = (prev.translation(), pose.translation());
                        let turned = prev.rotation().angle_between(pose.rotation()).to_degrees();
                        match p {
                            Primitive::TurnLeft | Primitive::TurnRight => {
                                if (turned - 10.0).abs() > 0.01 || t0.distance(t1) > 1e-5 {
                                    failures.push(format!(
                                        "{p:?}: turned {turned}°, moved {}",
                                        t0.distance(t1)
                                    ));
                                }
                                turns += 1;
                            }
                            Primitive::MoveForward => {
                                // 0.25 m along the camera's z axis, or blocked by the wall
                                let fwd = prev.rotation() * glam::Vec3::Z;
                                let step = t1 - t0;
                                if step.length() < 1e-6 {
                                    blocked += 1;
                                } else if (step - 0.25 * fwd).length() > 1e-4 || turned > 0.1 {
                                    failures.push(format!("forward moved {step} along {fwd}"));
                                } else {
                                    forwards += 1;
                                }
                            }
                            Primitive::Stop => {}
                        }
                        checked += 1;
                    }
                }
                last = Some((hd.sequence, pose));
            })
            .unwrap();
        if let Some(a) = out.action {
            sent.insert(out.action_sequence, a);
        }
        clock.advance(100_000_000);
        std::thread::sleep(Duration::from_millis(1));
    }
    eprintln!(
        "{checked} answered frames checked in {:.1} s: {turns} turns, {forwards} forward, {blocked} blocked; loop {:?}",
        t0.elapsed().as_secs_f64(),
        lp.counters
    );
    assert!(
        failures.is_empty(),
        "{} failures, first: {:?}",
        failures.len(),
        &failures[..failures.len().min(5)]
    );
    assert!(checked >= 300, "only {checked} answered frames in 90 s");
    assert!(
        turns > 50 && forwards > 20,
        "turns {turns}, forwards {forwards}, blocked {blocked}"
    );
    let c = &lp.counters;
    assert_eq!(c.rejected_frames, 0, "every frame validated");
}

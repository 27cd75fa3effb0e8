//! `vantage run` against `vantage sim` in real time, as a robot runs it: the ticks start on
//! the simulator's frame events, and the report folder gets the summary, the latencies and
//! the 3DGS map as `map.ply`, which reads back.

use std::process::Command;
use vantage_testkit::{unique_prefix, ChildGuard};

#[test]
fn vantage_run_writes_the_map_it_built_as_ply() {
    vantage_testkit::xdg();
    let prefix = unique_prefix("cli-run");
    let mut sim = ChildGuard(
        Command::new(env!("CARGO_BIN_EXE_vantage"))
            .args(["sim", "--mode", "real-time", "--prefix", &prefix])
            .args([
                "--width",
                "128",
                "--height",
                "128",
                "--scene",
                "procedural:7",
            ])
            .env("RUST_LOG", "warn")
            .spawn()
            .expect("spawning vantage sim"),
    );
    let dir = tempfile::tempdir().unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_vantage"))
        .args([
            "run",
            "--prefix",
            &prefix,
            "--seconds",
            "4",
            "--policy",
            "random",
        ])
        .args(["--set", "width=128", "--set", "height=128"])
        .arg("--output")
        .arg(dir.path())
        .env("RUST_LOG", "warn")
        .status()
        .expect("running vantage run");
    sim.stop();
    assert!(status.success(), "vantage run: {status}");
    for f in ["summary.json", "latency.txt", "map.ply"] {
        assert!(dir.path().join(f).exists(), "{f} written");
    }
    let map =
        vantage_recon::ply::read(&std::fs::read(dir.path().join("map.ply")).unwrap(), 1 << 20)
            .expect("map.ply reads back");
    assert!(map.len() > 100, "{} Gaussians", map.len());

    // the simulator signals each frame, so the tick follows the camera, not a timer of its
    // own (a loaded machine may start some ticks late or by the timer; most follow frames)
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap()).unwrap();
    let c = &summary["counters"];
    let (ticks, frame_wakes) = (
        c["ticks"].as_u64().unwrap(),
        c["frame_wakes"].as_u64().unwrap(),
    );
    assert!(ticks >= 20, "{summary}");
    assert!(
        frame_wakes * 2 >= ticks,
        "{frame_wakes} of {ticks} ticks started by a frame event"
    );
    // the simulator reports a primitive done in the step whose frame shows its end, so
    // decisions find the agent ready
    let (actions, ready) = (
        c["actions"].as_u64().unwrap(),
        c["ready_decisions"].as_u64().unwrap(),
    );
    assert!(
        actions > 0 && ready * 2 >= actions,
        "{ready} of {actions} decisions ready"
    );
}

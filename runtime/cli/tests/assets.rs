//! The asset rule seen from the command line: a missing asset is an error that names where it
//! looked, never a different scene; a committed policy is found from any folder.

use std::process::Command;

fn vantage() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_vantage"));
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .env("RUST_LOG", "error");
    c
}

#[test]
fn a_procedural_scene_without_its_furniture_is_refused_with_the_places_looked_in() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("no-assets-here");
    let out = vantage()
        .args([
            "render",
            "--scene",
            "procedural:0",
            "--width",
            "32",
            "--height",
            "32",
            "-o",
        ])
        .arg(dir.path().join("view.png"))
        .env("VANTAGE_ASSETS", &empty)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "rendered without its assets: {stderr}"
    );
    assert!(stderr.contains("habitat-chair.glb"), "{stderr}");
    assert!(stderr.contains(&empty.display().to_string()), "{stderr}");
    assert!(stderr.contains("VANTAGE_ASSETS"), "{stderr}");
    assert!(
        !dir.path().join("view.png").exists(),
        "no file from a failed render"
    );
}

#[test]
fn scenes_and_policies_resolve_from_outside_the_repository() {
    let dir = tempfile::tempdir().unwrap();
    vantage_testkit::run_ok(
        vantage().current_dir(dir.path()).args([
            "render",
            "--scene",
            "assets/scenes/habitat-simple-room.glb",
            "--width",
            "32",
            "--height",
            "32",
            "-o",
            "view.png",
        ]),
        "vantage render",
    );
    assert!(dir.path().join("view.png").is_file());
    // the test runs in runtime/cli, where `policies/` is not: the data root has it
    let agent: vantage_runtime::agents::AgentSpec =
        "policies/sift_keyframe_novelty".parse().unwrap();
    assert_eq!(agent.label(), "sift_keyframe_novelty");
}

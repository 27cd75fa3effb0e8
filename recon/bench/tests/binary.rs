//! The standalone binary runs a row and writes JSON that names every backend it timed; a bad
//! row is refused with the expected form.

use std::process::Command;

#[test]
fn the_binary_times_a_row_and_writes_its_json() {
    vantage_testkit::xdg();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bench.json");
    let status = Command::new(env!("CARGO_BIN_EXE_vantage-recon-bench"))
        .args(["--rows", "32x200", "--iterations", "1", "--no-gpu", "-o"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let backends: Vec<&str> = json["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["backend"].as_str().unwrap())
        .collect();
    assert_eq!(backends, ["cpu reference", "cpu footprint"]);
    assert!(json["rows"][1]["iterations_per_s"].as_f64().unwrap() > 0.0);
}

#[test]
fn a_malformed_row_is_refused_with_the_expected_form() {
    let out = Command::new(env!("CARGO_BIN_EXE_vantage-recon-bench"))
        .args(["--rows", "32by200"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("SIZExGAUSSIANS"), "{err}");
}

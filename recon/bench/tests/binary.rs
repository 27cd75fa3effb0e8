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
    let backends = vantage_testkit::strings(&json["rows"], "backend");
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

/// `--map`: a saved `.ply` is read and timed as a row of its own, named by its path; a file
/// that is not a 3DGS `.ply` is refused, naming it.
#[test]
fn a_saved_map_is_timed_as_its_own_row() {
    vantage_testkit::xdg();
    let dir = tempfile::tempdir().unwrap();
    // 300 Gaussians round the origin, where the benchmark's camera stands (their median)
    let mut g = vantage_recon::gaussians::Gaussians::with_capacity(300);
    for i in 0..300 {
        let a = i as f32 * 0.021;
        g.push(vantage_recon::gaussians::Splat {
            mean: glam::Vec3::new(2.0 * a.cos(), (i % 7) as f32 * 0.1 - 0.3, 2.0 * a.sin()),
            scale: glam::Vec3::splat(0.05),
            rotation: glam::Quat::IDENTITY,
            opacity: 0.7,
            colour: glam::Vec3::new(0.2, 0.5, 0.8),
        });
    }
    let ply = dir.path().join("map.ply");
    std::fs::write(&ply, vantage_recon::ply::write(&g)).unwrap();
    let out = dir.path().join("bench.json");
    let status = Command::new(env!("CARGO_BIN_EXE_vantage-recon-bench"))
        .args(["--rows", "32x200", "--iterations", "1", "--no-gpu", "--map"])
        .arg(&ply)
        .args(["--map-size", "48", "-o"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    let saved: Vec<_> = rows
        .iter()
        .filter(|r| r["map"].as_str() == Some(ply.to_str().unwrap()))
        .collect();
    assert_eq!(saved.len(), 2, "{rows:#?}");
    assert!(saved
        .iter()
        .all(|r| r["size"] == 48 && r["gaussians"].as_u64() >= Some(300)));
    assert!(rows.iter().any(|r| r["map"] == "synthetic"));

    let junk = dir.path().join("junk.ply");
    std::fs::write(&junk, b"not a ply").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_vantage-recon-bench"))
        .args(["--rows", "32x200", "--no-gpu", "--map"])
        .arg(&junk)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("junk.ply") && err.contains("3DGS"), "{err}");
}

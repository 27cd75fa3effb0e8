//! `vantage demo --rerun x.rrd` records what the run did, and the recording reads back with
//! Rerun's own Python SDK (its dataframe API, the version pinned beside the crate): the
//! entities exist, every tick is either logged or counted as dropped, every frame's image
//! either logged or counted, and the recorded path is the one `summary.json` reports.
#![cfg(feature = "rerun")]

use std::process::Command;

const READ: &str = r#"
import json, sys
from rerun.experimental import RrdReader
store = RrdReader(sys.argv[1]).stream().collect()
t = store.reader(index="tick").to_arrow_table()
cols = t.column_names
def present(col):
    return [v for v in t.column(col).to_pylist() if v is not None] if col in cols else []
strips = present("/world/trajectory:LineStrips3D:strips")
print(json.dumps({
    "columns": cols,
    "rows": t.num_rows,
    "images": len(present("/world/camera/image:Image:buffer")),
    "ticks": [v for v in t.column("tick").to_pylist()],
    "last_strip": strips[-1][-1] if strips else [],
}))
"#;

#[test]
fn a_demo_recording_reads_back_with_the_python_sdk() {
    vantage_testkit::xdg();
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("x.rrd");
    let report = dir.path().join("report");
    vantage_testkit::run_ok(
        Command::new(env!("CARGO_BIN_EXE_vantage"))
            .args(["demo", "--seconds", "3", "--policy", "frontier", "--rerun"])
            .arg(&rrd)
            .arg("--output")
            .arg(&report)
            .env("RUST_LOG", "warn"),
        "vantage demo --rerun",
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(report.join("summary.json")).unwrap()).unwrap();
    let out = vantage_testkit::run_ok(
        Command::new(vantage_testkit::python())
            .args(["-c", READ])
            .arg(&rrd),
        "reading the recording (rerun-sdk[datafusion]==0.36.3 in the venv: scripts/install-deps)",
    );
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let columns: Vec<&str> = got["columns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    for entity in [
        "/world/camera:Transform3D",
        "/world/camera/image:Pinhole",
        "/world/camera/image:Image",
        "/world/camera/image/depth:DepthImage",
        "/world/trajectory:LineStrips3D",
        "/world/map:GaussianSplats3D",
        "/map/render:Image",
        "/world/keyframes/",
        "/agent/action:TextLog",
        "/agent/map:Image",
        "/agent/reward:Scalars",
        "/agent/sift:Scalars",
        "/latency:Scalars",
        "/counters:Scalars",
    ] {
        assert!(
            columns.iter().any(|c| c.starts_with(entity)),
            "{entity} is in the recording: {columns:?}"
        );
    }
    let counters = &summary["counters"];
    let viewer = &summary["rerun"];
    let n = |v: &serde_json::Value| v.as_u64().unwrap();
    assert!(n(&counters["ticks"]) >= 20, "3 s at 10 Hz: {counters}");
    assert_eq!(
        n(&viewer["records"]) + n(&viewer["dropped"]),
        n(&counters["ticks"]),
        "every tick is logged or counted as dropped: {viewer}"
    );
    assert_eq!(
        n(&viewer["images"]) + n(&viewer["images_dropped"]),
        n(&counters["frames"]),
        "every frame's image (--rerun-image-every 1) is logged or counted: {viewer}"
    );
    assert_eq!(
        n(&got["images"]),
        n(&viewer["images"]),
        "the recording holds the images the run says it logged"
    );
    let recorded: Vec<[f64; 3]> = serde_json::from_value(got["last_strip"].clone()).unwrap();
    let reported: Vec<[f64; 3]> = serde_json::from_value(summary["trajectory"].clone()).unwrap();
    assert!(!reported.is_empty());
    assert_eq!(
        recorded.len(),
        reported.len(),
        "the recorded path has every pose"
    );
    for (a, b) in recorded.iter().zip(&reported) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-6, "{a:?} vs {b:?}");
        }
    }
}

/// The recording format changes between Rerun versions: the crate the binary records with
/// (Cargo.lock), the SDK and viewer in the venv, and the version install-deps pins agree.
#[test]
fn the_crate_and_the_viewer_are_one_rerun_version() {
    let root = vantage_testkit::root();
    let lock = std::fs::read_to_string(root.join("Cargo.lock")).unwrap();
    let crate_version = lock
        .split("[[package]]")
        .find(|p| p.contains("\nname = \"rerun\"\n"))
        .and_then(|p| p.lines().find_map(|l| l.strip_prefix("version = \"")))
        .map(|v| v.trim_end_matches('"').to_string())
        .expect("rerun is in Cargo.lock");
    let script = std::fs::read_to_string(root.join("scripts/install-deps")).unwrap();
    let pinned = script
        .lines()
        .find_map(|l| l.strip_prefix("RERUN_VERSION="))
        .expect("install-deps pins RERUN_VERSION");
    let out = vantage_testkit::run_ok(
        Command::new(vantage_testkit::python())
            .args(["-c", "import rerun; print(rerun.__version__)"]),
        "rerun-sdk in the venv (scripts/install-deps)",
    );
    let sdk = String::from_utf8(out.stdout).unwrap();
    assert_eq!(crate_version, pinned, "Cargo.lock vs install-deps");
    assert_eq!(sdk.trim(), pinned, "the venv's rerun-sdk vs install-deps");
}

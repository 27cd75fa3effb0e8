//! The benchmarks run (quick mode) and write well-formed JSON; no time is asserted.

/// Runs `vantage bench NAME --quick` into a temp dir; its JSON and the dir (kept alive).
fn quick(name: &str) -> (serde_json::Value, tempfile::TempDir) {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join(format!("{name}.json"));
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_vantage"))
        .args(["bench", name, "--quick", "-o"])
        .arg(&out)
        .env("RUST_LOG", "warn")
        .status()
        .unwrap();
    assert!(status.success(), "vantage bench {name} --quick failed");
    let json = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    (json, dir)
}

use serde_json::Value;

/// `json[key]`, an array of `n` rows (`what` they are, for the failure).
fn rows<'a>(json: &'a Value, key: &str, n: usize, what: &str) -> &'a [Value] {
    let rows = json[key].as_array().unwrap();
    assert_eq!(rows.len(), n, "{key}: {what}");
    rows
}

/// Each `row[key]` is a number above its floor.
fn above(row: &Value, floors: &[(&str, f64)]) {
    for &(key, floor) in floors {
        let v = row[key].as_f64();
        assert!(v.is_some_and(|v| v > floor), "{key} > {floor}: {row}");
    }
}

#[test]
fn sift_bench_quick_mode_writes_its_rows() {
    let (json, _dir) = quick("sift");
    let rows = rows(&json, "rows", 12, "4 sizes × 3 engines");
    for r in rows {
        assert_eq!(r["total"]["runs"], 3);
        let keys = ["speedup_vs_opencv_1_thread", "keypoints", "inliers"];
        above(r, &keys.map(|k| (k, 0.0)));
    }
    let engines: Vec<&str> = rows.iter().map(|r| r["engine"].as_str().unwrap()).collect();
    assert_eq!(engines.iter().filter(|e| **e == "native").count(), 4);
}

#[test]
fn mapper_quality_bench_quick_mode_scores_every_view() {
    let (json, _dir) = quick("mapper-quality");
    let keyframes = json["keyframes"].as_u64().unwrap() as usize;
    rows(&json, "training", keyframes, "one per keyframe");
    rows(&json, "interpolated", 1, "every 8th of 12");
    rows(&json, "scene", 4, "the scene views");
    let psnr = json["training_mean_psnr_db"].as_f64().unwrap();
    assert!(psnr > 10.0 && psnr < 60.0, "{psnr}");
    let observed = json["scene_mean_observed_fraction"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&observed), "{observed}");
}

#[test]
fn mapper_bench_quick_mode_writes_its_rows() {
    let (json, _dir) = quick("mapper");
    let rows = rows(&json, "rows", 3, "reference, footprint, GPU");
    for r in rows {
        above(r, &[("iterations_per_s", 0.0), ("gaussians", 999.0)]);
    }
    assert_eq!(rows[0]["backend"], "cpu reference");
    assert!(rows[0]["speedup_vs_reference"].is_null());
    assert_eq!(rows[1]["backend"], "cpu footprint");
    let keys = [
        "speedup_vs_reference",
        "blended_share",
        "pair_evaluations_per_s",
    ];
    above(&rows[1], &keys.map(|k| (k, 0.0)));
    assert!(rows[1]["blended_share"].as_f64() <= Some(1.0));
    above(&rows[2], &[("gpu_buffer_bytes", 0.0)]);
}

#[test]
fn transport_bench_quick_mode_compares_all_three_in_both_modes() {
    let (json, dir) = quick("transport");
    for r in rows(&json, "rows", 12, "3 transports × 2 sizes × 2 modes") {
        above(r, &[("samples", 17.0), ("p50_us", 0.0)]);
        if r["transport"] == "iceoryx2" {
            assert_eq!(r["p50_vs_iceoryx2"].as_f64().unwrap(), 1.0);
        }
    }
    assert!(dir.path().join("transport.png").exists());
}

#[test]
fn loop_bench_quick_mode_runs_against_the_simulator_process() {
    let (json, _dir) = quick("loop");
    for r in rows(&json, "rows", 2, "mapper off and on") {
        above(r, &[("ticks", 5.0), ("frames", 0.0)]);
        let stages = vantage_testkit::strings(&r["stages"], "stage");
        for s in ["capture", "inference", "reward", "publish", "tick"] {
            assert!(stages.contains(&s), "{s} in {stages:?}");
        }
        for s in r["stages"].as_array().unwrap() {
            assert!(s["histogram"].as_array().unwrap().len() > 1, "{s}");
        }
        // `make test` builds the interposer beside the binary, so the bench preloads it:
        // OpenCV's SIFT (reward) allocates, capture and publish do not
        if lib_beside_binary() {
            let [capture, _inference, reward, publish] =
                serde_json::from_value::<[u64; 4]>(r["c_allocs_by_stage"].clone()).unwrap();
            assert!(reward > 0, "{r}");
            assert_eq!((capture, publish), (0, 0), "{r}");
        }
    }
}

fn lib_beside_binary() -> bool {
    let exe = std::path::Path::new(env!("CARGO_BIN_EXE_vantage"));
    vantage_runtime::alloc_probe::interposer_beside(exe).is_some()
}

#[test]
fn memory_bench_quick_mode_samples_both_processes() {
    let (json, dir) = quick("memory");
    for r in rows(&json, "runs", 2, "mapper off and on") {
        let samples = r["samples"].as_array().unwrap();
        assert!(samples.len() >= 8, "3 s at 0.25 s: {r}");
        for s in samples.iter().skip(2) {
            assert!(s[1].as_f64().unwrap() > 1.0, "loop RSS {s}");
            assert!(s[2].as_f64().unwrap() > 1.0, "simulator RSS {s}");
        }
        assert!(r["loop_slope_mib_per_min"].as_f64().unwrap().is_finite());
    }
    assert!(dir.path().join("memory.png").exists());
}

#[test]
fn sim_bench_quick_mode_writes_render_and_step_rows() {
    let (json, _dir) = quick("sim");
    rows(&json, "render", 1, "one render row");
    for r in rows(&json, "steps", 4, "one row per per-step reward") {
        above(r, &[("steps_per_s", 0.0)]);
    }
}

/// The one-minute chaos soak: every malformed frame the injector sent is counted under its
/// reason, the loop recovers from each source kill, the stray keyframe with an absurd pose
/// is refused, and the processes killed mid-write leave only files that parse and resume.
/// Deadline misses are reported, not asserted (a debug build on a shared CI machine).
#[test]
fn soak_quick_mode_counts_every_fault_and_loses_nothing() {
    let (r, _dir) = quick("soak");
    assert_eq!(
        r["rejections_match"], true,
        "{}",
        r["counters"]["rejections"]
    );
    assert!(r["injected"]
        .as_object()
        .unwrap()
        .values()
        .any(|v| v.as_u64() > Some(0)));
    let restarts = r["restarts"].as_array().unwrap();
    assert!(restarts.len() >= 2, "{restarts:?}");
    for k in restarts {
        assert!(
            k["recovery_ms"].as_f64().is_some(),
            "a kill not recovered from: {k}"
        );
    }
    assert_eq!(r["stray_keyframes"], 2);
    assert_eq!(r["mapper"]["rejected"], 1, "{}", r["mapper"]);
    let kills = r["kills_mid_write"].as_array().unwrap();
    assert_eq!(kills.len(), 2);
    for k in kills {
        assert!(k["files_checked"].as_u64().unwrap() > 0, "{k}");
        assert_eq!(k["broken"].as_array().unwrap().len(), 0, "{k}");
        assert_eq!(k["recovered"], true, "{k}");
    }
    assert!(r["rss"].as_array().unwrap().len() >= 30);
}

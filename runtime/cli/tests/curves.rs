//! `vantage curves`: one run is redrawn as training draws it (six panels), several are
//! overlaid (four), from the committed policies' logs.

use std::path::Path;

fn curves(runs: &[&str], out: &Path) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_vantage"));
    c.arg("curves").env("RUST_LOG", "warn");
    for r in runs {
        c.arg("--run").arg(root.join(r));
    }
    let status = c.arg("-o").arg(out).status().unwrap();
    assert!(status.success(), "vantage curves {runs:?}");
}

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

#[test]
fn one_run_gets_its_six_panels_and_several_are_overlaid() {
    let dir = tempfile::tempdir().unwrap();
    let (one, two) = (dir.path().join("one.png"), dir.path().join("two.png"));
    curves(&["policies/goal_sector"], &one);
    curves(&["policies/novelty", "policies/goal_sector"], &two);
    let ((w1, h1), (w2, h2)) = (png_size(&one), png_size(&two));
    // 3 × 2 panels against 2 × 2
    assert_eq!((w1 * 2, h1), (w2 * 3, h2), "{w1}x{h1} against {w2}x{h2}");
    let missing = std::process::Command::new(env!("CARGO_BIN_EXE_vantage"))
        .args(["curves", "--run"])
        .arg(dir.path())
        .arg("-o")
        .arg(dir.path().join("none.png"))
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(!missing.status.success());
    assert!(!dir.path().join("none.png").exists());
}

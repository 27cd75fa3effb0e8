//! What vantage's tests share, written once: unique iceoryx2 service names, the guard that
//! stops a child process, small simulators, random Gaussian scenes, the repository's paths
//! and the reading of a report's JSON rows. A dev-dependency of every crate; nothing here
//! ships.

pub mod fuzz;
pub mod gaussians;

use std::path::PathBuf;
use std::process::{Command, Stdio};
pub use vantage_sim_bridge::child::ChildGuard;
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::{frame_layout, write_depth_mm, FrameHeader, Intrinsics};

/// An `XDG_RUNTIME_DIR` for this process and its children (Mesa wants one), set once.
pub fn xdg() -> PathBuf {
    let dir = std::env::temp_dir().join("vantage-xdg");
    std::fs::create_dir_all(&dir).expect("making the XDG_RUNTIME_DIR");
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
    dir
}

/// A service prefix unique to this process and call (`vantage-test/NAME/…`), so tests
/// running side by side never share iceoryx2 resources.
pub fn unique_prefix(test: &str) -> String {
    xdg();
    vantage_sim_bridge::node::unique_prefix(&format!("test/{test}"))
}

/// The embedded simulator in procedural room `scene` at `width × height`, seeded.
pub fn sim(scene: u64, width: u32, height: u32, seed: u64) -> Simulator {
    xdg();
    Simulator::new(
        &SceneSource::Procedural(scene),
        SimConfig::sized(width, height),
        seed,
    )
    .expect("starting the embedded simulator (is a Vulkan device, e.g. lavapipe, installed?)")
}

/// A frame header and payload (colour, then u16 mm depth) for a simulator observation in
/// episode 1, so a scorer or policy can be driven without IPC.
pub fn frame_of(
    obs: &vantage_sim_bridge::sim::Observation,
    k: Intrinsics,
    width: u32,
    height: u32,
    sequence: u64,
) -> (FrameHeader, Vec<u8>) {
    let (len, depth_offset) = frame_layout(width, height, true);
    let mut payload = vec![0u8; len];
    payload[..obs.rgb.len()].copy_from_slice(&obs.rgb);
    write_depth_mm(&obs.depth_m, &mut payload[depth_offset as usize..]);
    let header = FrameHeader {
        sequence,
        episode_id: 1,
        ..FrameHeader::rgbd(width, height, k, obs.world_from_camera)
    };
    (header, payload)
}

/// The test process's one GPU device (lavapipe without a GPU), opened once and shared, as a
/// vantage process shares one between the simulator and the mapper.
pub fn gpu() -> std::sync::Arc<vantage_sim_bridge::sim::render::Gpu> {
    static GPU: std::sync::OnceLock<std::sync::Arc<vantage_sim_bridge::sim::render::Gpu>> =
        std::sync::OnceLock::new();
    xdg();
    GPU.get_or_init(|| {
        std::sync::Arc::new(vantage_sim_bridge::sim::render::Gpu::new().expect(
            "a wgpu adapter (without a GPU: apt-get install mesa-vulkan-drivers libvulkan1)",
        ))
    })
    .clone()
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The venv's Python (with iceoryx2==0.10.0), which `scripts/install-deps` makes.
pub fn python() -> PathBuf {
    let p = root().join(".venv/bin/python");
    assert!(
        p.exists(),
        "{} is missing: run scripts/install-deps (it makes the venv with iceoryx2==0.10.0)",
        p.display()
    );
    p
}

/// The Python bridge (`python -m vantage_bridge`) with the stand-in simulator on `prefix`,
/// with extra arguments, stopped when the guard drops.
pub fn spawn_python_bridge(prefix: &str, args: &[&str]) -> ChildGuard {
    let child = Command::new(python())
        .args([
            "-m",
            "vantage_bridge",
            "--sim",
            "standin",
            "--prefix",
            prefix,
        ])
        .args(args)
        .env("PYTHONPATH", root().join("sim-bridge/python"))
        .env("XDG_RUNTIME_DIR", xdg())
        .stdout(Stdio::null())
        .spawn()
        .expect("starting the Python bridge");
    ChildGuard(child)
}

/// Deterministic test pattern for colour byte `i` of frame `sequence`.
pub fn pattern_rgb(i: usize, sequence: u64) -> u8 {
    ((i as u64 * 31 + sequence) % 251) as u8
}

/// Deterministic test pattern for depth sample `i` (millimetres).
pub fn pattern_depth(i: usize) -> u16 {
    ((i * 7) % 65_000) as u16
}

/// Runs `cmd` to completion and returns its output; panics with its stderr (and `what`, the
/// hint of what to install or check) when it fails to start or exits unsuccessfully.
pub fn run_ok(cmd: &mut std::process::Command, what: &str) -> std::process::Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: could not start {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{what}: {cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A binary glTF (GLB 2.0) container around a JSON chunk and a binary chunk, each padded to
/// 4 bytes (JSON with spaces, the binary with zeros), as the specification lays it out.
pub fn glb(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let mut json = json.to_vec();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let mut bin = bin.to_vec();
    bin.resize(bin.len().next_multiple_of(4), 0);
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((json.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&json);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    out
}

/// Asserts that `result` is an error whose message holds each of `words`; the message.
#[track_caller]
pub fn refused<T, E: std::fmt::Display>(result: Result<T, E>, words: &[&str]) -> String {
    let Err(e) = result.map_err(|e| e.to_string()) else {
        panic!("accepted where an error naming {words:?} was expected");
    };
    for w in words {
        assert!(e.contains(w), "{w:?} is not in the error: {e}");
    }
    e
}

/// The string field `key` of every element of the JSON array `rows` (a report's rows or
/// stages), in order; panics naming what is not there.
pub fn strings<'a>(rows: &'a serde_json::Value, key: &str) -> Vec<&'a str> {
    rows.as_array()
        .unwrap_or_else(|| panic!("not an array: {rows}"))
        .iter()
        .map(|r| {
            r[key]
                .as_str()
                .unwrap_or_else(|| panic!("no string field {key:?} in {r}"))
        })
        .collect()
}

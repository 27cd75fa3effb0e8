//! Times the onboard policy's two pieces — the observation encoding of a frame and the
//! network's forward — on a committed checkpoint, for a profiler or a quick before/after:
//! `cargo run --release -p vantage-policy --example forward -- [checkpoint] [frame side] [runs]`.

use std::time::Instant;
use vantage_policy::{checkpoint, obs, Inference};

fn median_us(mut f: impl FnMut(), runs: usize) -> f64 {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[runs / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args
        .first()
        .map_or("policies/sift_keyframe_novelty", |s| s.as_str());
    let side: usize = args.get(1).map_or(256, |s| s.parse().expect("frame side"));
    let runs: usize = args.get(2).map_or(2000, |s| s.parse().expect("runs"));
    let (ck, params) = checkpoint::load(std::path::Path::new(path)).expect("a checkpoint");
    let spec = ck.arch.obs;
    let mut net = Inference::new(ck.arch, params).expect("its weights");
    // a textured frame with depth, so no branch is always taken
    let rgb: Vec<u8> = (0..side * side * 3).map(|i| (i * 37 % 251) as u8).collect();
    let depth: Vec<u16> = (0..side * side).map(|i| (i * 13 % 9000) as u16).collect();
    let features = obs::features(&spec, 3, false, Some(1));
    let encode = median_us(
        || obs::encode(&spec, &rgb, Some(&depth), side, side, net.input_mut()),
        runs,
    );
    let mut sink = 0.0;
    let forward = median_us(|| sink += net.forward(&features).value, runs);
    println!(
        "{path}: {side}² frame → {}×{} observation: encode {encode:.1} µs, forward {forward:.1} µs (median of {runs}; {sink:.3})",
        spec.width, spec.height
    );
}

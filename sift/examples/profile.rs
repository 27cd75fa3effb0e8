//! Runs the detector on a synthetic textured image in a loop, for a profiler:
//! `cargo run --release -p vantage-sift --example profile -- [size] [frames] [evict MiB]
//! [grey file]` (`size` is `W` or `WxH`; a grey file, `W × H` bytes, replaces the synthetic
//! image, e.g. a simulator render's grey).
//! With `evict`, that many MiB are written between frames, as the loop's other stages (or
//! the other engines of `vantage bench sift`) push the detector's buffers out of the cache.

use vantage_sift::{ratio_matches, Detector, Features, Params};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, default: usize| args.get(i).map_or(default, |a| a.parse().unwrap());
    // `W` or `WxH`
    let (width, height) = match args.first().map(|a| a.split_once('x')) {
        Some(Some((w, h))) => (w.parse().unwrap(), h.parse().unwrap()),
        _ => (arg(0, 128), arg(0, 128)),
    };
    let frames = arg(1, 200);
    let mut img = vec![0u8; width * height];
    let mut s = 1u64;
    for (i, p) in img.iter_mut().enumerate() {
        let (x, y) = ((i % width) as f32, (i / width) as f32);
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let noise = (s >> 56) as f32 / 8.0;
        let v = 128.0
            + 50.0 * (x * 0.21).sin() * (y * 0.17).cos()
            + 30.0 * ((x + y) * 0.09).sin()
            + 20.0 * (x * 0.5 + (y * 0.3).sin() * 4.0).sin()
            + noise;
        *p = v.clamp(0.0, 255.0) as u8;
    }
    if let Some(path) = args.get(3) {
        img = std::fs::read(path).expect("reading the grey file");
        assert_eq!(
            img.len(),
            width * height,
            "the grey file is not {width}x{height}"
        );
    }
    let params = Params::default();
    let mut d = Detector::new(params, width, height);
    let mut f = Features::for_params(&params);
    let mut other = vec![0u8; arg(2, 0) << 20];
    let times = timed(frames, |i| {
        other.fill(i as u8);
        std::hint::black_box(&other);
        let t = std::time::Instant::now();
        d.detect(&img, &mut f);
        t.elapsed()
    });
    // every bit of every keypoint and descriptor, to compare two builds' features exactly
    let digest = f
        .keypoints
        .iter()
        .flat_map(|k| [k.x, k.y, k.size, k.angle, k.response])
        .chain(f.descriptors.iter().flatten().copied())
        .fold(0xcbf29ce484222325u64, |h, v| {
            (h ^ v.to_bits() as u64).wrapping_mul(0x100000001b3)
        });
    println!(
        "{width}x{height}: {} keypoints (digest {digest:016x}), ms per frame: min {:.2} p25 {:.2} median {:.2}",
        f.len(),
        times[0],
        times[frames / 4],
        times[frames / 2]
    );
    // the ratio test against the same frame shifted three pixels left
    let shifted: Vec<u8> = (0..width * height)
        .map(|i| img[(i / width) * width + (i % width + 3).min(width - 1)])
        .collect();
    let mut g = Features::for_params(&params);
    d.detect(&shifted, &mut g);
    let mut matches = Vec::with_capacity(params.kept());
    let times = timed(frames, |_| {
        let t = std::time::Instant::now();
        ratio_matches(&f, &g, 0.75, &mut matches);
        t.elapsed()
    });
    println!(
        "ratio test, {} × {} features: {} matches, ms: min {:.3} median {:.3}",
        f.len(),
        g.len(),
        matches.len(),
        times[0],
        times[frames / 2]
    );
}

/// `run(i)` for i in 0..n, its durations in ms, sorted.
fn timed(n: usize, mut run: impl FnMut(usize) -> std::time::Duration) -> Vec<f64> {
    let mut times: Vec<f64> = (0..n).map(|i| run(i).as_secs_f64() * 1e3).collect();
    times.sort_by(f64::total_cmp);
    times
}

//! The native SIFT engine against OpenCV's, the reference (issue: "Our own SIFT"):
//! (a) on simulator frames, the overlap probe's inliers and the keyframes chosen along a
//! 200-frame seeded path; (b) on real photographs with ground truth (the Oxford graffiti
//! pair and its homography, from Debian's opencv-doc; `scripts/install-deps` fetches them),
//! and under rotations and scalings of a real photograph: keypoint repeatability and the
//! share of ratio-test matches the true homography confirms.

mod common;

use common::{frame_of, sim};
use vantage_runtime::reward::keyframe::{KeyframeConfig, SiftKeyframeScorer};
use vantage_runtime::reward::sift::{Features, SiftBackend, SiftConfig, SiftEngine};
use vantage_runtime::reward::Scorer;
use vantage_sim_bridge::wire::{FrameView, Primitive};

const ENGINES: [SiftBackend; 2] = [SiftBackend::OpenCv, SiftBackend::Native];

fn engine(backend: SiftBackend, working_width: u32) -> SiftEngine {
    SiftEngine::new(SiftConfig {
        engine: backend,
        working_width,
        ..SiftConfig::default()
    })
    .unwrap()
}

/// `overlap_probe`'s walk: a reference frame, then ten steps forward or ten turns, each
/// frame matched against the reference. Summed over scenes and starts, per engine.
#[test]
fn overlap_probe_inliers_are_within_15_percent_of_opencvs() {
    let mut totals = [0usize; 2];
    for scene in [1u64, 4, 7] {
        for primitive in [Primitive::MoveForward, Primitive::TurnLeft] {
            let mut s = sim(scene, 1, 256);
            let k = s.config.intrinsics();
            let frames: Vec<Vec<u8>> = (0..11)
                .map(|i| {
                    if i > 0 {
                        s.step(primitive);
                    }
                    s.observe().unwrap().rgb
                })
                .collect();
            let mut row = [0usize; 2];
            for (e, backend) in ENGINES.iter().enumerate() {
                let mut sift = engine(*backend, 128);
                let mut reference = Features::default();
                sift.detect(&frames[0], 256, 256, &mut reference).unwrap();
                let mut cur = Features::default();
                for f in &frames[1..] {
                    sift.detect(f, 256, 256, &mut cur).unwrap();
                    row[e] += sift.match_pair(&reference, &cur, &k, 256).unwrap().inliers;
                }
                totals[e] += row[e];
            }
            println!(
                "procedural:{scene} {primitive:?}: inliers opencv {} native {}",
                row[0], row[1]
            );
        }
    }
    let ratio = totals[1] as f64 / totals[0] as f64;
    println!(
        "total inliers: opencv {} native {} (×{ratio:.3})",
        totals[0], totals[1]
    );
    assert!(
        (0.85..=1.15).contains(&ratio),
        "native inliers {} against OpenCV's {}: ×{ratio:.3}",
        totals[1],
        totals[0]
    );
}

/// A 200-frame capture along a seeded path; each engine's keyframe scorer picks keyframes;
/// a native keyframe is right when OpenCV took one within two frames of it.
#[test]
fn keyframes_along_a_seeded_path_agree_with_opencvs() {
    let mut s = sim(3, 11, 256);
    let k = s.config.intrinsics();
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut frames = Vec::new();
    for i in 0..200u64 {
        let obs = s.observe().unwrap();
        frames.push(frame_of(&obs, k, 256, 256, i + 1));
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        // mostly forward, turns in runs: a path that covers the rooms
        let p = match rng % 8 {
            0..=3 => Primitive::MoveForward,
            4 | 5 => Primitive::TurnLeft,
            _ => Primitive::TurnRight,
        };
        s.step(p);
    }
    let picks: Vec<Vec<usize>> = ENGINES
        .iter()
        .map(|&engine| {
            let sift = SiftConfig {
                engine,
                ..SiftConfig::default()
            };
            let mut scorer = SiftKeyframeScorer::new(sift, KeyframeConfig::default()).unwrap();
            frames
                .iter()
                .enumerate()
                .filter(|(_, (h, p))| {
                    scorer
                        .score(&FrameView::new(h, p).unwrap())
                        .unwrap()
                        .keyframe
                })
                .map(|(i, _)| i)
                .collect()
        })
        .collect();
    let near = |i: usize, set: &[usize]| set.iter().any(|&j| i.abs_diff(j) <= 2);
    let (opencv, native) = (&picks[0], &picks[1]);
    let precision =
        native.iter().filter(|&&i| near(i, opencv)).count() as f64 / native.len() as f64;
    let recall = opencv.iter().filter(|&&i| near(i, native)).count() as f64 / opencv.len() as f64;
    println!("keyframes: opencv {opencv:?}\n           native {native:?}\nprecision {precision:.3} recall {recall:.3}");
    assert!(
        opencv.len() >= 5,
        "the path should make keyframes: {opencv:?}"
    );
    assert!(
        precision >= 0.9 && recall >= 0.9,
        "precision {precision:.3}, recall {recall:.3}"
    );
}

/// A grey or RGB photograph as packed RGB8.
fn photo(name: &str) -> (Vec<u8>, u32, u32) {
    let path = vantage_testkit::root()
        .join("assets/opencv-photos")
        .join(name);
    let img = image::open(&path)
        .unwrap_or_else(|e| {
            panic!(
                "{}: {e} (run scripts/install-deps to fetch it)",
                path.display()
            )
        })
        .to_rgb8();
    let (w, h) = img.dimensions();
    (img.into_raw(), w, h)
}

type H = [[f64; 3]; 3];

fn apply(h: &H, p: [f32; 2]) -> [f32; 2] {
    let (x, y) = (p[0] as f64, p[1] as f64);
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    [
        ((h[0][0] * x + h[0][1] * y + h[0][2]) / w) as f32,
        ((h[1][0] * x + h[1][1] * y + h[1][2]) / w) as f32,
    ]
}

/// The similarity taking `(w, h)` pixels to a `scale`d, `degrees`-rotated copy about the
/// centre, the copy of size `(ow, oh)`; and the warped image (bilinear).
fn warp(rgb: &[u8], w: u32, h: u32, degrees: f64, scale: f64) -> (Vec<u8>, u32, u32, H) {
    let (s, c) = degrees.to_radians().sin_cos();
    let (ow, oh) = (
        (w as f64 * scale).round() as u32,
        (h as f64 * scale).round() as u32,
    );
    let (ow, oh) = if (degrees / 90.0).round() as i64 % 2 != 0 {
        (oh, ow)
    } else {
        (ow, oh)
    };
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (ox, oy) = ((ow as f64 - 1.0) / 2.0, (oh as f64 - 1.0) / 2.0);
    // out = S·R·(in − c) + o
    let hm: H = [
        [scale * c, -scale * s, ox - scale * (c * cx - s * cy)],
        [scale * s, scale * c, oy - scale * (s * cx + c * cy)],
        [0.0, 0.0, 1.0],
    ];
    let mut out = vec![0u8; (ow * oh * 3) as usize];
    for y in 0..oh {
        for x in 0..ow {
            // inverse: in = Rᵀ·(out − o)/S + c
            let (dx, dy) = ((x as f64 - ox) / scale, (y as f64 - oy) / scale);
            let (sx, sy) = (c * dx + s * dy + cx, -s * dx + c * dy + cy);
            if sx < 0.0 || sy < 0.0 || sx > (w - 1) as f64 || sy > (h - 1) as f64 {
                continue;
            }
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w as usize - 1), (y0 + 1).min(h as usize - 1));
            let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
            for ch in 0..3 {
                let at = |xx: usize, yy: usize| rgb[(yy * w as usize + xx) * 3 + ch] as f64;
                let v = (1.0 - fy) * ((1.0 - fx) * at(x0, y0) + fx * at(x1, y0))
                    + fy * ((1.0 - fx) * at(x0, y1) + fx * at(x1, y1));
                out[((y * ow + x) * 3) as usize + ch] = v.round() as u8;
            }
        }
    }
    (out, ow, oh, hm)
}

/// (repeatability, correct-match share, matches) of one engine on a pair related by `h`.
fn pair_quality(
    backend: SiftBackend,
    a: (&[u8], u32, u32),
    b: (&[u8], u32, u32),
    h: &H,
) -> (f64, f64, usize) {
    let mut sift = SiftEngine::new(SiftConfig {
        engine: backend,
        working_width: 0,
        max_features: 1000,
        ..SiftConfig::default()
    })
    .unwrap();
    let (mut fa, mut fb) = (Features::default(), Features::default());
    sift.detect(a.0, a.1, a.2, &mut fa).unwrap();
    sift.detect(b.0, b.1, b.2, &mut fb).unwrap();
    let pb = fb.positions();
    let inside = |p: [f32; 2]| p[0] >= 0.0 && p[1] >= 0.0 && p[0] < b.1 as f32 && p[1] < b.2 as f32;
    let (mut seen, mut repeated) = (0, 0);
    for p in fa.positions() {
        let q = apply(h, p);
        if !inside(q) {
            continue;
        }
        seen += 1;
        if pb.iter().any(|r| (r[0] - q[0]).hypot(r[1] - q[1]) <= 2.5) {
            repeated += 1;
        }
    }
    let n = sift.ratio_matches(&fa, &fb).unwrap();
    let correct = sift
        .matched_points()
        .iter()
        .filter(|(p, q)| {
            let t = apply(h, *p);
            (t[0] - q[0]).hypot(t[1] - q[1]) <= 3.0
        })
        .count();
    (
        repeated as f64 / seen.max(1) as f64,
        correct as f64 / n.max(1) as f64,
        n,
    )
}

fn read_homography(name: &str) -> H {
    let path = vantage_testkit::root()
        .join("assets/opencv-photos")
        .join(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run scripts/install-deps)", path.display()));
    let data = text
        .split("<data>")
        .nth(1)
        .and_then(|t| t.split("</data>").next())
        .unwrap();
    let v: Vec<f64> = data
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    assert_eq!(v.len(), 9);
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

/// Two RGB8 images (pixels, width, height) and the homography from the first to the second.
struct Case {
    label: String,
    a: (Vec<u8>, u32, u32),
    b: (Vec<u8>, u32, u32),
    h: H,
}

#[test]
fn on_real_photographs_native_repeatability_and_match_precision_are_within_10_percent() {
    let (g1, w1, h1) = photo("graf1.png");
    let (g3, w3, h3) = photo("graf3.png");
    let (bx, bw, bh) = photo("box_in_scene.png");
    let mut cases = vec![Case {
        label: "graf1→graf3 (true homography)".into(),
        a: (g1.clone(), w1, h1),
        b: (g3, w3, h3),
        h: read_homography("H1to3p.xml"),
    }];
    for (deg, scale) in [(30.0, 1.0), (90.0, 1.0), (0.0, 0.6), (45.0, 0.75)] {
        let (out, ow, oh, hm) = warp(&bx, bw, bh, deg, scale);
        cases.push(Case {
            label: format!("box_in_scene rotated {deg}°, scaled ×{scale}"),
            a: (bx.clone(), bw, bh),
            b: (out, ow, oh),
            h: hm,
        });
    }
    let mut failures = Vec::new();
    for Case { label, a, b, h } in &cases {
        let q: Vec<(f64, f64, usize)> = ENGINES
            .iter()
            .map(|&e| pair_quality(e, (&a.0, a.1, a.2), (&b.0, b.1, b.2), h))
            .collect();
        println!(
            "{label}: repeatability opencv {:.3} native {:.3}; correct matches opencv {:.3} of {} native {:.3} of {}",
            q[0].0, q[1].0, q[0].1, q[0].2, q[1].1, q[1].2
        );
        if q[1].0 < 0.9 * q[0].0 {
            failures.push(format!(
                "{label}: repeatability {:.3} against {:.3}",
                q[1].0, q[0].0
            ));
        }
        if q[1].1 < 0.9 * q[0].1 {
            failures.push(format!(
                "{label}: correct matches {:.3} against {:.3}",
                q[1].1, q[0].1
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

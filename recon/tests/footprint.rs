//! The fast CPU path (`cpu::footprint`) against the plain reference: the same images to the
//! bit and the same gradients within 1e-4 of the largest, on dense random scenes (many
//! splats per tile, saturated pixels, splats straddling tile edges), frames whose sides are
//! not multiples of the tile, 3DGS's cut-offs and the smooth ones of the gradient tests, at
//! SH degree 0 and 3.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vantage_recon::cpu::footprint::Pipeline;
use vantage_recon::cpu::*;
use vantage_recon::gaussians::{Camera, Gaussians, Grads};
use vantage_testkit::gaussians::{random_gaussians, SceneSpec};

fn scene(seed: u64, n: usize, degree: u32) -> Gaussians {
    let spec = SceneSpec {
        half_extent: Vec3::new(1.2, 1.2, 0.8),
        scale: 0.005..0.15,
        aspect: Some(0.3..3.0),
        rotation: 2.0,
        opacity: 0.01..0.99,
        colour: None,
        sh_rest: 0.2,
        sh_grey: true,
    };
    random_gaussians(seed, n, degree, &spec)
}

/// Equal to the bit, or the first pixel that is not.
fn same<T: PartialEq + std::fmt::Debug>(fast: &[T], reference: &[T], what: &str, plane: &str) {
    assert_eq!(fast.len(), reference.len(), "{what}: {plane}");
    if let Some(i) = (0..fast.len()).find(|&i| fast[i] != reference[i]) {
        panic!(
            "{what}: {plane} differs first at pixel {i}: fast {:?}, reference {:?}",
            fast[i], reference[i]
        );
    }
}

fn compare(seed: u64, n: usize, degree: u32, width: u32, height: u32, cutoffs: Cutoffs) {
    let g = scene(seed, n, degree);
    let cam = Camera::look_at(Vec3::new(0.2, -0.1, 3.0), Vec3::ZERO, width, height, 1.1);
    let mut splats = Vec::new();
    project(&g, &cam, &cutoffs, &mut splats);
    let mut tiles = Tiles::default();
    bin_tiles(&splats, width, height, &mut tiles);
    let bg = Vec3::new(0.1, 0.2, 0.3);
    let (mut reference, mut fast) = (Rendered::default(), Rendered::default());
    rasterize(
        Pass::new(&splats, &tiles, bg, &cutoffs),
        width,
        height,
        &mut reference,
    );
    Pipeline::new(Threads::ONE).rasterize(
        Pass::new(&splats, &tiles, bg, &cutoffs),
        width,
        height,
        &mut fast,
    );
    let what = format!("seed {seed}, {n} splats, degree {degree}, {width}×{height}, {cutoffs:?}");
    assert!(
        reference.final_t.iter().filter(|t| **t < 0.01).count() > 0,
        "{what}: no saturated pixel, the early stop is not exercised"
    );
    same(&fast.colour, &reference.colour, &what, "colour");
    same(&fast.depth, &reference.depth, &what, "depth");
    same(&fast.final_t, &reference.final_t, &what, "final T");
    same(&fast.last, &reference.last, &what, "last contributor");

    let px = (width * height) as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    let dl = PixelGrads {
        colour: (0..px)
            .map(|_| Vec3::new(rng.random_range(-1.0..1.0), rng.random(), -0.4))
            .collect(),
        depth: (0..px).map(|_| rng.random_range(-0.1..0.1)).collect(),
    };
    let mut want = Grads::zeros(g.len());
    backward(
        &g,
        &cam,
        Pass::new(&splats, &tiles, bg, &cutoffs),
        &reference,
        &dl,
        &mut want,
    );
    let mut got = Grads::zeros(g.len());
    let mut pipeline = Pipeline::new(Threads::ONE);
    // twice through the same buffers: what a reused buffer holds must not leak in
    for _ in 0..2 {
        got.clear(g.len());
        pipeline.backward(
            &g,
            &cam,
            Pass::new(&splats, &tiles, bg, &cutoffs),
            &fast,
            &dl,
            &mut got,
        );
    }
    // fast against the reference
    vantage_testkit::gaussians::assert_gradients_within(&g, &got, &want, 1e-4, &what);
}

#[test]
fn the_footprint_path_renders_the_reference_image_and_its_gradients() {
    for (seed, n, degree, w, h) in [
        (1, 600, 0, 64, 64),
        (2, 1500, 0, 72, 40),
        (3, 400, 3, 33, 47),
        (4, 3000, 0, 128, 96),
    ] {
        compare(seed, n, degree, w, h, Cutoffs::default());
    }
    compare(5, 300, 3, 40, 24, Cutoffs::smooth());
}

/// The opacity-aware radius (`Cutoffs::extent`): a faint splat lands in fewer tiles, and no
/// pixel changes — the same scene binned at the full 3σ renders the same image to the bit.
#[test]
fn faint_splats_land_in_fewer_tiles_and_no_pixel_changes() {
    let (width, height) = (96, 80);
    let cutoffs = Cutoffs::default();
    let mut g = scene(6, 2000, 0);
    // a few too faint to reach the cut-off anywhere, a few just above it
    for i in 0..40 {
        g.opacity_logits[i] =
            vantage_recon::gaussians::logit(if i % 2 == 0 { 0.003 } else { 0.0045 });
    }
    let cam = Camera::look_at(Vec3::new(0.2, -0.1, 3.0), Vec3::ZERO, width, height, 1.1);
    let mut splats = Vec::new();
    project(&g, &cam, &cutoffs, &mut splats);
    assert!(
        !splats.iter().any(|s| s.index < 40 && s.index % 2 == 0),
        "a splat below the cut-off at its centre was kept"
    );
    let just_above = splats.iter().filter(|s| s.index < 40).count();
    assert!(
        just_above > 0,
        "no splat just above the cut-off was in view"
    );
    // the same splats at the full extent: 3σ of the 2D covariance's largest eigenvalue
    let mut full = splats.clone();
    let mut shrunk = 0;
    for s in &mut full {
        let (a, b, c) = (s.conic.x, s.conic.y, s.conic.z);
        let det = a * c - b * b;
        let (ca, cc) = (c / det, a / det);
        let cb = -b / det;
        let mid = 0.5 * (ca + cc);
        let lambda = mid + (mid * mid - (ca * cc - cb * cb)).max(0.1).sqrt();
        let r = (cutoffs.sigma_extent * lambda.sqrt()).ceil();
        if r > s.radius {
            shrunk += 1;
        }
        s.radius = s.radius.max(r);
    }
    let bg = Vec3::new(0.1, 0.2, 0.3);
    let render = |splats: &[Projected]| {
        let mut tiles = Tiles::default();
        bin_tiles(splats, width, height, &mut tiles);
        let mut out = Rendered::default();
        rasterize(
            Pass::new(splats, &tiles, bg, &cutoffs),
            width,
            height,
            &mut out,
        );
        (tiles.lists.len(), out)
    };
    let (pairs, bounded) = render(&splats);
    let (full_pairs, reference) = render(&full);
    assert!(
        shrunk > splats.len() / 10 && pairs < full_pairs,
        "the bound shrank {shrunk} of {} splats, {pairs} intersections against {full_pairs}",
        splats.len()
    );
    let what = format!("{pairs} intersections against {full_pairs}");
    same(&bounded.colour, &reference.colour, &what, "colour");
    same(&bounded.depth, &reference.depth, &what, "depth");
    same(&bounded.final_t, &reference.final_t, &what, "final T");
}

/// Tiles go to whichever thread is free (`cpu::Threads`), so which thread shades a tile
/// changes from run to run; the image and the gradients must not: the same to the bit on
/// 1, 2 and 4 threads, and twice on 4.
#[test]
fn images_and_gradients_are_the_same_to_the_bit_on_any_thread_count() {
    let (width, height) = (88, 72);
    let cutoffs = Cutoffs::default();
    let g = scene(8, 2500, 3);
    let cam = Camera::look_at(Vec3::new(0.2, -0.1, 3.0), Vec3::ZERO, width, height, 1.1);
    let mut splats = Vec::new();
    project(&g, &cam, &cutoffs, &mut splats);
    let mut tiles = Tiles::default();
    bin_tiles(&splats, width, height, &mut tiles);
    let pass = Pass::new(&splats, &tiles, Vec3::new(0.1, 0.2, 0.3), &cutoffs);
    let px = (width * height) as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let dl = PixelGrads {
        colour: (0..px)
            .map(|_| Vec3::new(rng.random_range(-1.0..1.0), rng.random(), -0.4))
            .collect(),
        depth: (0..px).map(|_| rng.random_range(-0.1..0.1)).collect(),
    };
    let run = |threads: usize| {
        let mut pipeline = Pipeline::new(Threads::new(threads).unwrap());
        let mut out = Rendered::default();
        let counts = pipeline.rasterize(pass, width, height, &mut out);
        let mut grads = Grads::zeros(g.len());
        pipeline.backward(&g, &cam, pass, &out, &dl, &mut grads);
        (out, counts, grads)
    };
    let (want, want_counts, want_grads) = run(1);
    assert!(
        want_grads
            .means
            .iter()
            .filter(|m| **m != Vec3::ZERO)
            .count()
            > g.len() / 4,
        "too few Gaussians got a gradient for the comparison to mean much"
    );
    for threads in [2, 4, 4] {
        let (got, counts, grads) = run(threads);
        let what = format!("{threads} threads");
        same(&got.colour, &want.colour, &what, "colour");
        same(&got.depth, &want.depth, &what, "depth");
        same(&got.final_t, &want.final_t, &what, "final T");
        same(&got.last, &want.last, &what, "last contributor");
        assert_eq!(counts, want_counts, "{what}: pair counts");
        same(&grads.means, &want_grads.means, &what, "mean gradients");
        same(
            &grads.log_scales,
            &want_grads.log_scales,
            &what,
            "log-scale gradients",
        );
        same(
            &grads.rotations,
            &want_grads.rotations,
            &what,
            "rotation gradients",
        );
        same(
            &grads.opacity_logits,
            &want_grads.opacity_logits,
            &what,
            "opacity gradients",
        );
        same(&grads.sh_dc, &want_grads.sh_dc, &what, "SH DC gradients");
        same(
            &grads.sh_rest,
            &want_grads.sh_rest,
            &what,
            "SH rest gradients",
        );
    }
}

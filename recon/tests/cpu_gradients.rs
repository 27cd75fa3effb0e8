//! The CPU reference's backward pass against central finite differences of its forward pass,
//! on random small scenes. Loss: L = Σ wc·colour + wd·depth with random per-pixel weights
//! (linear, so ∂L/∂outputs are the weights). Central differences with h = 2e-4 on every
//! stored parameter; tolerance |fd − analytic| ≤ 2e-2 · max(1, |analytic|) (f32 forward, f64
//! sums), a step that fails is retried once with h = 5e-5. Run with `Cutoffs::smooth()` (no
//! 1/255 alpha cut-off, 7σ footprints): with 3DGS's cut-offs the forward pass jumps by ~1e-3
//! where an alpha crosses 1/255, which a difference step can straddle; the backward pass is
//! the same code either way. Scenes at SH degree 0 and 3 (random bands 1–3: the colour then
//! depends on the view direction, so the means' gradients include that path).

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vantage_recon::cpu::project::clamped_tangents;
use vantage_recon::cpu::*;
use vantage_recon::gaussians::{Camera, Gaussians, Grads};
use vantage_testkit::gaussians::{place_beside, random_gaussians, random_pixel_grads, SceneSpec};

fn scene(seed: u64, n: usize, degree: u32) -> (Gaussians, Camera) {
    let spec = SceneSpec {
        half_extent: Vec3::new(0.6, 0.6, 0.5),
        scale: 0.08..0.25,
        aspect: None,
        rotation: 1.0,
        opacity: 0.3..0.7,
        colour: Some(0.1..0.9),
        sh_rest: 0.3,
        sh_grey: false,
    };
    let mut g = random_gaussians(seed, n, degree, &spec);
    // a non-unit quaternion exercises the normalisation's gradient
    g.rotations[0] = [0.3, -0.2, 0.1, 1.4];
    let cam = Camera::look_at(
        Vec3::new(0.3, -0.2, 3.0),
        Vec3::ZERO,
        32,
        32,
        60f32.to_radians(),
    );
    (g, cam)
}

/// The reference forward pass: project → bin → rasterize.
fn render(g: &Gaussians, cam: &Camera, bg: Vec3, cutoffs: &Cutoffs) -> Rendered {
    vantage_testkit::gaussians::reference_render(g, cam, bg, cutoffs).2
}

/// Σ w · outputs: a linear loss whose gradient with respect to the outputs is `w`.
fn loss(g: &Gaussians, cam: &Camera, w: &PixelGrads, bg: Vec3) -> f64 {
    let r = render(g, cam, bg, &Cutoffs::smooth());
    r.colour
        .iter()
        .zip(&w.colour)
        .map(|(c, k)| c.dot(*k) as f64)
        .sum::<f64>()
        + r.depth
            .iter()
            .zip(&w.depth)
            .map(|(d, k)| (d * k) as f64)
            .sum::<f64>()
}

#[test]
fn cpu_gradients_match_central_finite_differences() {
    for (seed, degree, beside) in [
        (0u64, 0u32, 0usize),
        (1, 0, 0),
        (2, 0, 0),
        (3, 3, 0),
        (4, 1, 0),
        (5, 0, 3),
    ] {
        let (mut g, cam) = scene(seed, 6, degree);
        // Gaussians beside the view: the Jacobian's clamped tangent is in the chain
        place_beside(&mut g, &cam, beside, 1.0..1.5, seed);
        for i in 0..beside {
            let (_, inside) = clamped_tangents(&cam, cam.camera_from_world(g.means[i]));
            assert!(!inside[0] || !inside[1], "gaussian {i} is clamped");
        }
        let per = g.parameters_per_gaussian();
        let n = (cam.width * cam.height) as usize;
        let w = random_pixel_grads(100 + seed, n, 0.3);
        let bg = Vec3::new(0.2, 0.5, 0.1);
        let mut splats = Vec::new();
        project(&g, &cam, &Cutoffs::smooth(), &mut splats);
        assert_eq!(splats.len(), g.len(), "all splats reach the image");
        let mut tiles = Tiles::default();
        bin_tiles(&splats, cam.width, cam.height, &mut tiles);
        let mut r = Rendered::default();
        rasterize(
            Pass::new(&splats, &tiles, bg, &Cutoffs::smooth()),
            cam.width,
            cam.height,
            &mut r,
        );
        let mut grads = Grads::zeros(g.len());
        let dl = w.clone();
        backward(
            &g,
            &cam,
            Pass::new(&splats, &tiles, bg, &Cutoffs::smooth()),
            &r,
            &dl,
            &mut grads,
        );

        let central = |k: usize, h: f32| {
            let (mut plus, mut minus) = (g.clone(), g.clone());
            *plus.parameter_mut(k) += h;
            *minus.parameter_mut(k) -= h;
            ((loss(&plus, &cam, &w, bg) - loss(&minus, &cam, &w, bg)) / (2.0 * h as f64)) as f32
        };
        let mut worst = 0.0f32;
        for k in 0..g.parameter_count() {
            let an = grads.parameter(k, per);
            let rel = |fd: f32| (fd - an).abs() / an.abs().max(1.0);
            let mut fd = central(k, 2e-4);
            if rel(fd) > 2e-2 {
                fd = central(k, 5e-5);
            }
            let err = rel(fd);
            worst = worst.max(err);
            if std::env::var_os("FD_DEBUG").is_some() {
                println!(
                    "{k:3} g{} f{:2}: fd {fd:10.4} an {an:10.4} err {err:.3}",
                    k / per,
                    k % per
                );
                continue;
            }
            assert!(
                err <= 2e-2,
                "seed {seed}, SH degree {degree}, parameter {k} (gaussian {}, field {}): finite difference {fd}, analytic {an}",
                k / per,
                k % per
            );
        }
        println!(
            "seed {seed}, SH degree {degree}: worst relative error {worst:.2e} over {} parameters",
            g.parameter_count()
        );
    }
}

/// Rasterize and backward run in bands of tile rows on threads: the image is bit-identical
/// for any band count, the gradients equal up to rounding (the bands' sums are added in
/// another order than one thread's).
#[test]
fn bands_change_the_image_not_at_all_and_the_gradients_only_by_rounding() {
    let (g, _) = scene(9, 40, 0);
    let cam = Camera::look_at(Vec3::new(0.2, 0.1, 2.5), Vec3::ZERO, 72, 56, 1.2);
    let cutoffs = Cutoffs::default();
    let mut splats = Vec::new();
    project(&g, &cam, &cutoffs, &mut splats);
    let mut tiles = Tiles::default();
    bin_tiles(&splats, cam.width, cam.height, &mut tiles);
    let bg = Vec3::new(0.1, 0.2, 0.3);
    let n = (cam.width * cam.height) as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let dl = PixelGrads {
        colour: (0..n)
            .map(|_| Vec3::new(rng.random(), rng.random_range(-1.0..1.0), 0.3))
            .collect(),
        depth: (0..n).map(|_| rng.random_range(-0.1..0.1)).collect(),
    };
    let run = |bands: usize| {
        let mut r = Rendered::default();
        rasterize_in_bands(
            Pass::new(&splats, &tiles, bg, &cutoffs),
            cam.width,
            cam.height,
            bands,
            &mut r,
        );
        let mut grads = Grads::zeros(g.len());
        backward_in_bands(
            &g,
            &cam,
            Pass::new(&splats, &tiles, bg, &cutoffs),
            &r,
            &dl,
            bands,
            &mut grads,
        );
        (r, grads)
    };
    let (one, one_g) = run(1);
    assert!(one.alpha.iter().any(|a| *a > 0.5));
    for bands in [2, 3, 4, 16] {
        let (r, grads) = run(bands);
        assert_eq!(r.colour, one.colour, "{bands} bands");
        assert_eq!(r.last, one.last, "{bands} bands");
        assert_eq!(r.final_t, one.final_t, "{bands} bands");
        let what = format!("{bands} bands");
        vantage_testkit::gaussians::assert_gradients_within(&g, &grads, &one_g, 1e-5, &what);
    }
}

/// A small Gaussian beside the camera, just past the near plane, stays a small splat far
/// outside the image: without the tangent clamp its Jacobian (f·x/z²) made it a splat of
/// ~45 px σ that covered a 32² frame (what occluded the dense capture's views near walls).
#[test]
fn a_gaussian_beside_the_camera_near_its_plane_does_not_cover_the_frame() {
    let (mut g, cam) = scene(0, 1, 0);
    g.means[0] = cam.centre + cam.rotation * Vec3::new(0.3, 0.0, 0.06);
    g.log_scales[0] = Vec3::splat(0.02f32.ln());
    g.opacity_logits[0] = 4.0;
    let r = render(&g, &cam, Vec3::ZERO, &Cutoffs::default());
    let covered = r.alpha.iter().filter(|a| **a > 0.01).count();
    assert!(
        covered < 8,
        "{covered} of {} pixels covered by a 2 cm Gaussian 30 cm beside the camera",
        r.alpha.len()
    );
}

/// A focal length no camera has (found by the keyframe fuzz target before the wire refused
/// it): the tangent limits are −∞ and NaN, and projecting must not panic.
#[test]
fn a_degenerate_focal_length_does_not_panic_the_projection() {
    let (g, mut cam) = scene(0, 4, 0);
    // and the principal point right of the image, so one limit is −∞ + ∞
    (cam.fx, cam.cx) = (1.1e-38, 3.0 * cam.width as f32);
    for i in 0..g.len() {
        let p = cam.camera_from_world(g.means[i]);
        let _ = clamped_tangents(&cam, p);
    }
    let _ = render(&g, &cam, Vec3::ZERO, &Cutoffs::default());
}

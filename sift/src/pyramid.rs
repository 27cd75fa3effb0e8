//! The Gaussian pyramid (OpenCV's `buildGaussianPyramid`), every level allocated once for
//! one working size. The difference-of-Gaussian pyramid (`buildDoGPyramid`) is not stored:
//! the detector takes its rows' differences as it scans (the same values, one subtraction
//! each), which saves writing and reading back five images an octave.

use crate::blur::{gaussian_kernel, pump, ring_for, Blur, Progress};
use crate::Params;

/// Blur assumed already in the camera image (Lowe's 0.5).
const INIT_SIGMA: f32 = 0.5;

#[derive(Debug, Clone)]
pub struct Pyramid {
    pub octaves: usize,
    /// Gaussian levels per octave: layers + 3.
    pub levels: usize,
    /// Width and height of each octave.
    pub dims: Vec<(usize, usize)>,
    /// `octaves × levels` images, octave-major.
    pub gauss: Vec<Vec<f32>>,
    base_kernel: Vec<f32>,
    /// Kernel taking level i−1 to level i (index 0 unused).
    kernels: Vec<Vec<f32>>,
    upsample: bool,
    input: Vec<f32>,
    /// The input's rows widened 2× (upsampling only).
    wide: Vec<f32>,
    base: Vec<f32>,
    blur: Blur,
    /// Per level, the ring of its blur (level 0's for the first octave's base kernel).
    rings: Vec<Vec<f32>>,
    /// Per level, how far its blur has gone in the octave being built.
    progress: Vec<Progress>,
}

impl Pyramid {
    pub fn new(params: &Params, width: usize, height: usize) -> Self {
        let layers = params.octave_layers;
        let levels = layers + 3;
        let (bw, bh) = if params.upsample {
            (width * 2, height * 2)
        } else {
            (width, height)
        };
        let first = if params.upsample { -1.0 } else { 0.0 };
        let octaves = (((bw.min(bh) as f64).log2() - 2.0).round() - first).max(1.0) as usize;
        let dims: Vec<(usize, usize)> = (0..octaves).map(|o| (bw >> o, bh >> o)).collect();
        let sigma = params.sigma;
        let k = 2f32.powf(1.0 / layers as f32);
        let mut kernels = vec![Vec::new()];
        for i in 1..levels {
            let prev = k.powi(i as i32 - 1) * sigma;
            let total = prev * k;
            kernels.push(gaussian_kernel((total * total - prev * prev).sqrt()));
        }
        let init = if params.upsample {
            INIT_SIGMA * 2.0
        } else {
            INIT_SIGMA
        };
        let base_kernel = gaussian_kernel((sigma * sigma - init * init).max(0.01).sqrt());
        let max_taps = kernels
            .iter()
            .map(Vec::len)
            .chain([base_kernel.len()])
            .max()
            .unwrap_or(1);
        let mut gauss = Vec::with_capacity(octaves * levels);
        for &(w, h) in &dims {
            for _ in 0..levels {
                gauss.push(vec![0.0; w * h]);
            }
        }
        let rings = (0..levels)
            .map(|i| {
                let taps = if i == 0 { &base_kernel } else { &kernels[i] }.len();
                ring_for(bw, taps)
            })
            .collect();
        Pyramid {
            octaves,
            levels,
            dims,
            gauss,
            base_kernel,
            kernels,
            upsample: params.upsample,
            input: vec![0.0; width * height],
            wide: vec![
                0.0;
                if params.upsample {
                    2 * width * height
                } else {
                    0
                }
            ],
            base: vec![0.0; bw * bh],
            blur: Blur::new(bw, max_taps),
            rings,
            progress: vec![Progress::default(); levels],
        }
    }

    /// Takes a `width × height` grey image for the octaves' [`Pyramid::advance`].
    pub fn start(&mut self, grey: &[u8], width: usize, height: usize) {
        for (f, &g) in self.input.iter_mut().zip(grey) {
            *f = g as f32;
        }
        if self.upsample {
            upsample2(&self.input, width, height, &mut self.wide, &mut self.base);
        } else {
            self.base.copy_from_slice(&self.input);
        }
    }

    /// Starts an octave's levels ([`Pyramid::advance`]); the octave before must be built.
    pub fn begin_octave(&mut self) {
        self.progress.fill(Progress::default());
    }

    /// Row `y` of octave `o`'s first level, and every row of its other levels that it lets
    /// their blurs write: an octave's levels are made together, down the image, each
    /// level's blur taking the rows of the one before as they are written, while they are
    /// still in the cache (one level after another read each back from memory at the larger
    /// sizes). Rows are taken in order from 0; after the last, every level is complete.
    pub fn advance(&mut self, o: usize, y: usize) {
        let (bw, bh) = self.dims[0];
        let (w, h) = self.dims[o];
        let levels = self.levels;
        let layers = levels - 3;
        let (done, octave) = self.gauss.split_at_mut(o * levels);
        let octave = &mut octave[..levels];
        if o == 0 {
            let (at, k) = (&mut self.progress[0], &self.base_kernel);
            let (ring, dst) = (&mut self.rings[0], &mut octave[0]);
            pump(
                &mut self.blur,
                ring,
                at,
                &self.base,
                bh,
                y + 1,
                dst,
                bw,
                bh,
                k,
            );
        } else {
            // every other pixel of the previous octave's level `layers` (2σ)
            let src = &done[(o - 1) * levels + layers];
            let pw = self.dims[o - 1].0;
            for (x, d) in octave[0][y * w..(y + 1) * w].iter_mut().enumerate() {
                *d = src[2 * y * pw + 2 * x];
            }
            self.progress[0].done = y + 1;
        }
        for i in 1..levels {
            let ready = self.progress[i - 1].done;
            let (before, rest) = octave.split_at_mut(i);
            let (at, ring, k) = (&mut self.progress[i], &mut self.rings[i], &self.kernels[i]);
            let src = &before[i - 1];
            pump(
                &mut self.blur,
                ring,
                at,
                src,
                ready,
                h,
                &mut rest[0],
                w,
                h,
                k,
            );
        }
    }

    /// The rows of the octave being built that every level holds.
    pub fn rows_ready(&self) -> usize {
        self.progress.iter().map(|p| p.done).min().unwrap_or(0)
    }
}

/// 2× bilinear enlargement with pixel centres aligned (`INTER_LINEAR`): each output pixel is
/// ¾ of its nearer and ¼ of its farther input neighbour on each axis, edges clamped. Each
/// input row is widened once into `wide` (`2w × h`); the rows are then blended whole.
fn upsample2(src: &[f32], w: usize, h: usize, wide: &mut [f32], dst: &mut [f32]) {
    let dw = 2 * w;
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let out = &mut wide[y * dw..(y + 1) * dw];
        for x in 0..w {
            let (left, right) = (row[x.saturating_sub(1)], row[(x + 1).min(w - 1)]);
            out[2 * x] = 0.75 * row[x] + 0.25 * left;
            out[2 * x + 1] = 0.75 * row[x] + 0.25 * right;
        }
    }
    for oy in 0..2 * h {
        let y0 = oy / 2;
        let y1 = if oy % 2 == 1 {
            (y0 + 1).min(h - 1)
        } else {
            y0.saturating_sub(1)
        };
        let (near, far) = (&wide[y0 * dw..(y0 + 1) * dw], &wide[y1 * dw..(y1 + 1) * dw]);
        for ((d, &n), &f) in dst[oy * dw..(oy + 1) * dw].iter_mut().zip(near).zip(far) {
            *d = 0.75 * n + 0.25 * f;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn octave_layout_is_opencvs() {
        let p = Pyramid::new(&Params::default(), 128, 128);
        // log2(256) − 2 + 1 = 7 octaves of 6 levels, from 256² down to 4²
        assert_eq!(p.octaves, 7);
        assert_eq!(p.levels, 6);
        assert_eq!(p.dims[0], (256, 256));
        assert_eq!(p.dims[6], (4, 4));
        let q = Pyramid::new(&Params::default(), 640, 480);
        assert_eq!(q.dims[0], (1280, 960));
        assert_eq!(q.octaves, 9);
    }

    #[test]
    fn upsampling_a_ramp_interpolates_between_pixel_centres() {
        let src = [0.0, 4.0, 8.0, 12.0];
        let mut dst = [0.0; 8 * 2];
        upsample2(&src, 4, 1, &mut [0.0; 8], &mut dst);
        assert_eq!(&dst[..8], &[0.0, 1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 12.0]);
    }
}

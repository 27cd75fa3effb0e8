//! Frames to network input: a box filter down to the observation size, colour to [0, 1],
//! depth to metres / [`DEPTH_SCALE_M`] (clamped to 1, invalid depth 0), channel-major; plus
//! the feature vector. Writes into caller buffers: nothing is allocated.

use crate::{ObsSpec, ACTIONS, FEATURES};

/// Depth that maps to 1.0 in the depth channel, metres.
pub const DEPTH_SCALE_M: f32 = 10.0;

/// The source range `start..end` of output bin `i` of `bins` over `len` samples, for a box
/// filter: at least one sample (where bins outnumber samples, neighbours share one), never
/// past `len`.
pub fn box_bin(i: usize, bins: usize, len: usize) -> (usize, usize) {
    let start = i * len / bins;
    let end = ((i + 1) * len / bins).max(start + 1).min(len);
    (start, end)
}

/// Encodes an RGB8 frame (`width × height`, row-major) and its optional depth in millimetres
/// into `out` (`spec.len()` values). A spec with depth and a frame without writes 0s. The
/// seen channel (the last) is left as it is: the agent that keeps the memory writes it.
pub fn encode(
    spec: &ObsSpec,
    rgb: &[u8],
    depth_mm: Option<&[u16]>,
    width: usize,
    height: usize,
    out: &mut [f32],
) {
    let (ow, oh) = (spec.width as usize, spec.height as usize);
    let plane = ow * oh;
    debug_assert_eq!(out.len(), spec.len());
    for oy in 0..oh {
        let (y0, y1) = box_bin(oy, oh, height);
        for ox in 0..ow {
            let (x0, x1) = box_bin(ox, ow, width);
            // whole row segments, so the sums run without a bounds check or a branch per
            // pixel; depth sums are exact integers (an invalid 0 adds nothing)
            let mut sum = [0u32; 3];
            let (mut dsum, mut dn) = (0u64, 0u32);
            for y in y0..y1 {
                let row = &rgb[(y * width + x0) * 3..(y * width + x1) * 3];
                // four pixels a step: independent sums, fewer loop tests
                let quads = row.chunks_exact(12);
                for px in quads.remainder().chunks_exact(3) {
                    sum[0] += px[0] as u32;
                    sum[1] += px[1] as u32;
                    sum[2] += px[2] as u32;
                }
                for q in quads {
                    for c in 0..3 {
                        sum[c] += q[c] as u32 + q[c + 3] as u32 + q[c + 6] as u32 + q[c + 9] as u32;
                    }
                }
                if let Some(d) = depth_mm {
                    let (mut row_sum, mut row_n) = (0u32, 0u32);
                    for &v in &d[y * width + x0..y * width + x1] {
                        row_sum += v as u32;
                        row_n += (v > 0) as u32;
                    }
                    dsum += row_sum as u64;
                    dn += row_n;
                }
            }
            let dsum = dsum as f32;
            let n = ((y1 - y0) * (x1 - x0)).max(1) as f32;
            let i = oy * ow + ox;
            for c in 0..3 {
                out[c * plane + i] = sum[c] as f32 / (255.0 * n);
            }
            if spec.depth {
                out[3 * plane + i] = if dn > 0 {
                    (dsum / dn as f32 / 1000.0 / DEPTH_SCALE_M).min(1.0)
                } else {
                    0.0
                };
            }
        }
    }
}

/// The feature vector: step / episode_steps (saturating at 1), collided, previous action.
pub fn features(
    spec: &ObsSpec,
    step: u32,
    collided: bool,
    previous: Option<usize>,
) -> [f32; FEATURES] {
    let mut f = [0f32; FEATURES];
    f[0] = (step as f32 / spec.episode_steps as f32).min(1.0);
    f[1] = collided as u8 as f32;
    if let Some(a) = previous.filter(|&a| a < ACTIONS) {
        f[2 + a] = 1.0;
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against a per-pixel box filter on a frame whose size the observation does not divide.
    #[test]
    fn box_filter_matches_a_plain_one_for_any_ratio() {
        let (w, h) = (37usize, 23usize);
        let spec = ObsSpec {
            width: 8,
            height: 5,
            depth: true,
            seen: false,
            map: false,
            episode_steps: 10,
        };
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7919 % 256) as u8).collect();
        let depth: Vec<u16> = (0..w * h)
            .map(|i| {
                if i % 5 == 0 {
                    0
                } else {
                    (i * 104_729 % 60_000) as u16
                }
            })
            .collect();
        let mut out = vec![0f32; spec.len()];
        encode(&spec, &rgb, Some(&depth), w, h, &mut out);
        let plane = 40;
        for oy in 0..5 {
            for ox in 0..8 {
                let (y0, y1) = (oy * h / 5, ((oy + 1) * h / 5).max(oy * h / 5 + 1));
                let (x0, x1) = (ox * w / 8, ((ox + 1) * w / 8).max(ox * w / 8 + 1));
                let (mut s, mut d, mut dn) = ([0f64; 3], 0f64, 0f64);
                for y in y0..y1 {
                    for x in x0..x1 {
                        for c in 0..3 {
                            s[c] += rgb[(y * w + x) * 3 + c] as f64;
                        }
                        let v = depth[y * w + x];
                        if v > 0 {
                            d += v as f64;
                            dn += 1.0;
                        }
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)) as f64;
                let i = oy * 8 + ox;
                for c in 0..3 {
                    let want = s[c] / (255.0 * n);
                    assert!(
                        (out[c * plane + i] as f64 - want).abs() < 1e-6,
                        "({ox},{oy}) c{c}"
                    );
                }
                let want = if dn > 0.0 {
                    (d / dn / 10_000.0).min(1.0)
                } else {
                    0.0
                };
                assert!(
                    (out[3 * plane + i] as f64 - want).abs() < 1e-6,
                    "({ox},{oy}) depth"
                );
            }
        }
    }

    #[test]
    fn box_filter_and_depth() {
        let spec = ObsSpec {
            width: 2,
            height: 1,
            depth: true,
            seen: false,
            map: false,
            episode_steps: 10,
        };
        // 4x2 frame: left half red 255, right half green 51; depth 2 m left, 0 (invalid) and 30 m right
        let mut rgb = vec![0u8; 4 * 2 * 3];
        let mut depth = vec![0u16; 8];
        for y in 0..2 {
            for x in 0..4 {
                let p = (y * 4 + x) * 3;
                if x < 2 {
                    rgb[p] = 255;
                    depth[y * 4 + x] = 2000;
                } else {
                    rgb[p + 1] = 51;
                    depth[y * 4 + x] = if x == 2 { 0 } else { 30000 };
                }
            }
        }
        let mut out = vec![0f32; spec.len()];
        encode(&spec, &rgb, Some(&depth), 4, 2, &mut out);
        assert_eq!(out, vec![1.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.2, 1.0]);
        let f = features(&spec, 5, true, Some(2));
        assert_eq!(f, [0.5, 1.0, 0.0, 0.0, 1.0]);
        assert_eq!(features(&spec, 50, false, None), [1.0, 0.0, 0.0, 0.0, 0.0]);
    }
}

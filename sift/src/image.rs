//! From the camera's RGB8 frame to the detector's grey working image: OpenCV's
//! `COLOR_RGB2GRAY` (fixed point, rounded) and `INTER_AREA` resizing, so both engines see the
//! same pixels.

/// Grey from packed RGB8, `0.299 R + 0.587 G + 0.114 B` in OpenCV's 14-bit fixed point.
pub fn grey_from_rgb(rgb: &[u8], grey: &mut [u8]) {
    for (g, p) in grey.iter_mut().zip(rgb.chunks_exact(3)) {
        let v = p[0] as u32 * 4899 + p[1] as u32 * 9617 + p[2] as u32 * 1868;
        *g = ((v + (1 << 13)) >> 14) as u8;
    }
}

/// One output pixel's share of an input pixel along one axis.
#[derive(Debug, Clone, Copy)]
struct Tap {
    out: u32,
    src: u32,
    weight: f32,
}

/// Area-average resizing (OpenCV's `INTER_AREA` for shrinking) from a fixed input size to a
/// fixed output size; the weights and the intermediate row buffer are made once.
#[derive(Debug, Clone)]
pub struct Resampler {
    pub src: (usize, usize),
    pub dst: (usize, usize),
    x_taps: Vec<Tap>,
    y_taps: Vec<Tap>,
    /// The horizontally resized image, src height × dst width.
    rows: Vec<f32>,
    column: Vec<f32>,
}

fn taps(src: usize, dst: usize) -> Vec<Tap> {
    let scale = src as f64 / dst as f64;
    let mut taps = Vec::new();
    for out in 0..dst {
        let (a, b) = (out as f64 * scale, (out + 1) as f64 * scale);
        let mut s = a.floor() as usize;
        while (s as f64) < b && s < src {
            let overlap = (b.min(s as f64 + 1.0) - a.max(s as f64)).max(0.0);
            if overlap > 1e-9 {
                taps.push(Tap {
                    out: out as u32,
                    src: s as u32,
                    weight: (overlap / scale) as f32,
                });
            }
            s += 1;
        }
    }
    taps
}

impl Resampler {
    /// `dst` no larger than `src` on either axis (enlarging is not area averaging).
    pub fn new(src: (usize, usize), dst: (usize, usize)) -> Self {
        assert!(
            dst.0 <= src.0 && dst.1 <= src.1 && dst.0 > 0 && dst.1 > 0,
            "area resize shrinks: {src:?} -> {dst:?}"
        );
        Resampler {
            src,
            dst,
            x_taps: taps(src.0, dst.0),
            y_taps: taps(src.1, dst.1),
            rows: vec![0.0; src.1 * dst.0],
            column: vec![0.0; dst.1],
        }
    }

    /// Resizes `input` (src width × height, u8) into `out` (dst, u8, rounded).
    pub fn resize(&mut self, input: &[u8], out: &mut [u8]) {
        let (sw, sh) = self.src;
        let (dw, dh) = self.dst;
        debug_assert!(input.len() >= sw * sh && out.len() >= dw * dh);
        self.rows.fill(0.0);
        for y in 0..sh {
            let row = &input[y * sw..(y + 1) * sw];
            let acc = &mut self.rows[y * dw..(y + 1) * dw];
            for t in &self.x_taps {
                acc[t.out as usize] += t.weight * row[t.src as usize] as f32;
            }
        }
        for x in 0..dw {
            self.column.fill(0.0);
            for t in &self.y_taps {
                self.column[t.out as usize] += t.weight * self.rows[t.src as usize * dw + x];
            }
            for (y, v) in self.column.iter().enumerate() {
                out[y * dw + x] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_matches_opencv_weights() {
        let mut g = [0u8; 3];
        grey_from_rgb(&[255, 0, 0, 0, 255, 0, 10, 20, 30], &mut g);
        // 0.299·255 = 76.2, 0.587·255 = 149.7, 2.99 + 11.74 + 3.42 = 18.15
        assert_eq!(g, [76, 150, 18]);
    }

    #[test]
    fn area_resize_averages_blocks_and_keeps_a_flat_image_flat() {
        let src: Vec<u8> = (0..16).map(|i| (i * 10) as u8).collect();
        let mut r = Resampler::new((4, 4), (2, 2));
        let mut out = [0u8; 4];
        r.resize(&src, &mut out);
        // top-left block: 0, 10, 40, 50 → 25
        assert_eq!(out, [25, 45, 105, 125]);
        let flat = vec![77u8; 7 * 5];
        let mut r = Resampler::new((7, 5), (3, 2));
        let mut out = [0u8; 6];
        r.resize(&flat, &mut out);
        assert!(out.iter().all(|&v| v == 77), "{out:?}");
    }
}

//! Scale-space extrema, their refinement, orientation and the cap (OpenCV's
//! `findScaleSpaceExtrema`, `adjustLocalExtrema`, `calcOrientationHist`,
//! `removeDuplicatedSorted` and `retainBest`), then the descriptors.

use crate::describe::{describe, window_of, Gradients, LevelGradients};
use crate::pyramid::Pyramid;
use crate::{Features, Keypoint, Params};
use std::collections::{BinaryHeap, VecDeque};

/// Extrema closer than this to an octave's edge are skipped.
const BORDER: usize = 5;
const MAX_INTERP_STEPS: usize = 5;
const ORI_BINS: usize = 36;
const ORI_RADIUS: f32 = 3.0 * 1.5;
const ORI_SIG_FCTR: f32 = 1.5;
const ORI_PEAK_RATIO: f32 = 0.8;
/// Largest orientation window radius kept (σ of 3.6 octave pixels needs 16).
const MAX_ORI_RADIUS: usize = 40;
/// Samples in one row of the largest orientation window.
const ORI_ROW: usize = 2 * MAX_ORI_RADIUS + 1;

/// Detects and describes SIFT features on grey images of one size.
#[derive(Debug, Clone)]
pub struct Detector {
    pub params: Params,
    pub width: usize,
    pub height: usize,
    pyramid: Pyramid,
    grads: Gradients,
    /// The strongest refined extrema of the frame (the weakest on top, to be replaced).
    extrema: BinaryHeap<Weakest>,
    /// The same, strongest first.
    ranked: Vec<Extremum>,
    candidates: Vec<Keypoint>,
    overflow: usize,
    /// One row's extremum test result.
    mask: Vec<u8>,
    /// Per DoG layer of an octave, one row's 3×3 maximum and minimum ([`window3`]).
    window_max: Vec<Vec<f32>>,
    window_min: Vec<Vec<f32>>,
    /// The 3-row maximum and minimum a [`window3`] call reduces across.
    column_max: Vec<f32>,
    column_min: Vec<f32>,
    /// The kept keypoints' indices in the order they are described.
    order: Vec<u32>,
    /// Pixels of an octave that passed the extremum test, to refine: (layer, row, column).
    pending: VecDeque<(u32, u32, u32)>,
}

/// A refined extremum, in its octave's pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Extremum {
    octave: usize,
    r: usize,
    c: usize,
    layer: usize,
    xr: f32,
    xc: f32,
    xi: f32,
    contrast: f32,
}

impl Extremum {
    fn response(&self) -> f32 {
        self.contrast.abs()
    }
}

/// A refinement that would read rows of its octave not built yet.
#[derive(Debug, Clone, Copy, PartialEq)]
struct NotReady;

/// Rows a pixel's refinement waits behind the newest one built: its steps mostly move a row
/// or none, so most refine on the first try, while their rows are still in the cache.
const REFINE_LAG: usize = 6;

/// An extremum ordered by weakness, so that a max-heap keeps the weakest on top.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Weakest(Extremum);

impl Eq for Weakest {}

impl PartialOrd for Weakest {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Weakest {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other.0.response().total_cmp(&self.0.response())
    }
}

impl Detector {
    /// Allocates every buffer for `width × height` images.
    pub fn new(params: Params, width: usize, height: usize) -> Self {
        let pyramid = Pyramid::new(&params, width, height);
        let grads = Gradients::new(&pyramid, params.octave_layers);
        // the widest octave's row
        let row = width.max(1) * if params.upsample { 2 } else { 1 };
        Detector {
            params,
            width,
            height,
            grads,
            pyramid,
            extrema: BinaryHeap::with_capacity(params.capacity()),
            ranked: Vec::with_capacity(params.capacity()),
            candidates: Vec::with_capacity(params.capacity()),
            overflow: 0,
            mask: vec![0; row],
            window_max: vec![vec![0.0; row]; params.octave_layers + 2],
            window_min: vec![vec![0.0; row]; params.octave_layers + 2],
            column_max: vec![0.0; row + 2],
            column_min: vec![0.0; row + 2],
            order: Vec::with_capacity(params.capacity()),
            // a whole row's worst case, and room for a textured octave's candidates
            pending: VecDeque::with_capacity(
                (params.octave_layers * row).max(8 * params.capacity()),
            ),
        }
    }

    /// Keypoints and descriptors of a `width × height` grey image into `out` (which keeps
    /// its capacity: made by [`Features::for_params`], it never grows).
    pub fn detect(&mut self, grey: &[u8], out: &mut Features) {
        assert!(
            grey.len() >= self.width * self.height,
            "grey image too small"
        );
        self.pyramid.start(grey, self.width, self.height);
        self.grads.reset();
        self.candidates.clear();
        self.overflow = 0;
        for o in 0..self.pyramid.octaves {
            self.build_and_scan(o);
        }
        // OpenCV orients every extremum, then keeps the strongest keypoints; a keypoint's
        // response is its extremum's, so orienting the extrema strongest first until the cap
        // is reached (and every tie of the last) keeps the same keypoints for less work
        self.ranked.clear();
        self.ranked.extend(self.extrema.drain().map(|w| w.0));
        self.ranked.sort_unstable_by(|a, b| {
            b.response()
                .total_cmp(&a.response())
                .then((a.octave, a.layer, a.r, a.c).cmp(&(b.octave, b.layer, b.r, b.c)))
        });
        // two scan pixels can refine to one extremum: OpenCV drops the copies' keypoints
        self.ranked.dedup();
        let kept = self.params.kept();
        let mut cut = None;
        for k in 0..self.ranked.len() {
            let e = self.ranked[k];
            if cut.is_some_and(|r: f32| e.response() < r) {
                break;
            }
            self.orient(e);
            if cut.is_none() && self.params.max_features > 0 && self.candidates.len() >= kept {
                cut = Some(e.response());
            }
        }
        // OpenCV: sort, drop exact duplicates, keep the strongest
        let c = &mut self.candidates;
        c.sort_unstable_by(|a, b| {
            (b.x, b.y, b.size, b.angle)
                .partial_cmp(&(a.x, a.y, a.size, a.angle))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        c.dedup_by(|a, b| a.x == b.x && a.y == b.y && a.size == b.size && a.angle == b.angle);
        let kept = self.params.kept();
        if c.len() > kept {
            c.select_nth_unstable_by(kept - 1, |a, b| b.response.total_cmp(&a.response));
            c.truncate(kept);
        }
        out.keypoints.clear();
        out.descriptors.clear();
        out.overflow = self.overflow;
        let first = if self.params.upsample { -1 } else { 0 };
        let levels = self.pyramid.levels;
        let level_of = |kp: &Keypoint| (kp.octave - first) as usize * levels + kp.layer as usize;
        // described level by level, top to bottom, so that neighbouring windows share the
        // cache lines of their gradients; stored in the candidates' order
        self.order.clear();
        self.order.extend(0..self.candidates.len() as u32);
        let c = &self.candidates;
        self.order
            .sort_unstable_by_key(|&i| (level_of(&c[i as usize]), c[i as usize].y.to_bits()));
        out.keypoints.extend_from_slice(c);
        out.descriptors.resize(c.len(), [0.0; 128]);
        for &i in &self.order {
            let kp = &c[i as usize];
            let o = (kp.octave - first) as usize;
            let (w, h) = self.pyramid.dims[o];
            let (centre, radius) = window_of(kp, w, h);
            let g = self.grads.window(
                &self.pyramid.gauss[level_of(kp)],
                o,
                kp.layer as usize,
                (w, h),
                centre,
                radius,
            );
            out.descriptors[i as usize] = describe(kp, g, w, h);
        }
        out.pack_detected();
    }

    /// Builds octave `o` and finds its extrema. Each row is tested as soon as every level
    /// holds the rows its 3×3×3 neighbourhoods read, and the pixels that pass are refined,
    /// in the order they were found, a few rows later (refinement may move to other rows:
    /// one that would read a row not yet built waits, and those behind it with it), while
    /// the rows are still in the cache. Should the waiting pixels fill `pending`, the rest
    /// of the octave is tested after it is built, with the same results.
    fn build_and_scan(&mut self, o: usize) {
        let (w, h) = self.pyramid.dims[o];
        self.pyramid.begin_octave();
        self.pending.clear();
        let scans = w > 2 * BORDER && h > 2 * BORDER;
        let span = w.saturating_sub(2 * BORDER);
        // the next row to test; it stays put once `pending` cannot hold a row's worst case
        let mut next = scans.then_some(BORDER);
        for y in 0..h {
            self.pyramid.advance(o, y);
            let ready = self.pyramid.rows_ready();
            while let Some(r) = next.filter(|&r| r < h - BORDER && r + 1 < ready) {
                let room = self.pending.capacity() - self.pending.len();
                if self.params.octave_layers * span > room {
                    break;
                }
                self.mark(o, r);
                next = Some(r + 1);
            }
            self.refine_pending(o, ready);
        }
        self.refine_pending(o, h);
        if let Some(from) = next {
            for r in from..h.saturating_sub(BORDER) {
                self.mark(o, r);
                self.refine_pending(o, h);
            }
        }
    }

    /// Refines the pixels in `pending` in order, and keeps the extrema they give, while the
    /// octave's first `rows` rows are enough (all of them once `rows` is its height).
    fn refine_pending(&mut self, o: usize, rows: usize) {
        let complete = rows == self.pyramid.dims[o].1;
        while let Some(&(layer, r, c)) = self.pending.front() {
            if !complete && r as usize + REFINE_LAG >= rows {
                return;
            }
            let at = (layer as usize, r as usize, c as usize);
            match self.refine(o, at, rows) {
                Err(NotReady) => return,
                Ok(found) => {
                    self.pending.pop_front();
                    if let Some(e) = found {
                        self.keep(e);
                    }
                }
            }
        }
    }

    /// Row `r` of every layer of octave `o`: each DoG layer's 3×3 maximum and minimum of the
    /// row once ([`window3`], from the Gaussian levels), then per layer the test against its
    /// own and its two neighbours' ([`extrema`]); the pixels that pass go to `pending`.
    fn mark(&mut self, o: usize, r: usize) {
        let (w, _) = self.pyramid.dims[o];
        let layers = self.params.octave_layers;
        let threshold = (0.5 * self.params.contrast_threshold / layers as f32 * 255.0).floor();
        let levels = self.pyramid.levels;
        let span = w - 2 * BORDER;
        let gauss = &self.pyramid.gauss[o * levels..(o + 1) * levels];
        // rows y − 1, y, y + 1 of Gaussian level l, one extra sample at each end
        let rows = move |l: usize| {
            [r - 1, r, r + 1].map(|y| &gauss[l][y * w + BORDER - 1..y * w + BORDER + span + 1])
        };
        for l in 0..levels - 1 {
            window3(
                rows(l),
                rows(l + 1),
                &mut self.column_max[..span + 2],
                &mut self.column_min[..span + 2],
                &mut self.window_max[l][..span],
                &mut self.window_min[l][..span],
            );
        }
        for layer in 1..=layers {
            let (below, above) = (&gauss[layer][r * w..], &gauss[layer + 1][r * w..]);
            let his = [layer - 1, layer, layer + 1].map(|l| &self.window_max[l][..span]);
            let los = [layer - 1, layer, layer + 1].map(|l| &self.window_min[l][..span]);
            let centre = [&below[BORDER..BORDER + span], &above[BORDER..BORDER + span]];
            extrema(centre, his, los, threshold, &mut self.mask[..span]);
            let mut i = 0;
            while i < span {
                // eight at a time past the (many) pixels that are not extrema
                if i + 8 <= span && self.mask[i..i + 8] == [0; 8] {
                    i += 8;
                    continue;
                }
                if self.mask[i] != 0 {
                    self.pending
                        .push_back((layer as u32, r as u32, (BORDER + i) as u32));
                }
                i += 1;
            }
        }
    }

    /// Holds `e` among the frame's strongest extrema, or counts it dropped.
    fn keep(&mut self, e: Extremum) {
        if self.extrema.len() < self.extrema.capacity() {
            self.extrema.push(Weakest(e));
            return;
        }
        self.overflow += 1;
        if let Some(mut weakest) = self.extrema.peek_mut() {
            if e.response() > weakest.0.response() {
                *weakest = Weakest(e);
            }
        }
    }

    /// Quadratic fit of the DoG around (r, c, layer), moving to the neighbour up to five
    /// times; then the contrast and edge tests. `Err(NotReady)` when it would read row
    /// `rows` or one below it (not built yet).
    fn refine(
        &self,
        o: usize,
        (mut layer, mut r, mut c): (usize, usize, usize),
        rows: usize,
    ) -> Result<Option<Extremum>, NotReady> {
        let p = &self.params;
        let layers = p.octave_layers;
        let (w, h) = self.pyramid.dims[o];
        let levels = self.pyramid.levels;
        let img_scale = 1.0 / 255.0;
        let deriv = img_scale * 0.5;
        let second = img_scale;
        let cross = img_scale * 0.25;
        let (mut xi, mut xr, mut xc) = (0.0f32, 0.0f32, 0.0f32);
        let mut converged = false;
        let gauss = &self.pyramid.gauss[o * levels..(o + 1) * levels];
        let derivs = |layer: usize, r: usize, c: usize| {
            // DoG layer l is Gaussian level l + 1 minus level l
            let (img, prev, next) = (layer, layer - 1, layer + 1);
            let at = |l: usize, y: usize, x: usize| gauss[l + 1][y * w + x] - gauss[l][y * w + x];
            let d = [
                (at(img, r, c + 1) - at(img, r, c - 1)) * deriv,
                (at(img, r + 1, c) - at(img, r - 1, c)) * deriv,
                (at(next, r, c) - at(prev, r, c)) * deriv,
            ];
            let v2 = at(img, r, c) * 2.0;
            let dxx = (at(img, r, c + 1) + at(img, r, c - 1) - v2) * second;
            let dyy = (at(img, r + 1, c) + at(img, r - 1, c) - v2) * second;
            let dss = (at(next, r, c) + at(prev, r, c) - v2) * second;
            let dxy = (at(img, r + 1, c + 1) - at(img, r + 1, c - 1) - at(img, r - 1, c + 1)
                + at(img, r - 1, c - 1))
                * cross;
            let dxs = (at(next, r, c + 1) - at(next, r, c - 1) - at(prev, r, c + 1)
                + at(prev, r, c - 1))
                * cross;
            let dys = (at(next, r + 1, c) - at(next, r - 1, c) - at(prev, r + 1, c)
                + at(prev, r - 1, c))
                * cross;
            (
                d,
                [[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]],
                at(img, r, c),
            )
        };
        for _ in 0..MAX_INTERP_STEPS {
            if r + 1 >= rows {
                return Err(NotReady);
            }
            let (d, hm, _) = derivs(layer, r, c);
            let Some(x) = solve3(hm, d) else {
                return Ok(None);
            };
            (xc, xr, xi) = (-x[0], -x[1], -x[2]);
            if xi.abs() < 0.5 && xr.abs() < 0.5 && xc.abs() < 0.5 {
                converged = true;
                break;
            }
            let big = (i32::MAX / 3) as f32;
            if xi.abs() > big || xr.abs() > big || xc.abs() > big {
                return Ok(None);
            }
            let nc = c as i64 + xc.round() as i64;
            let nr = r as i64 + xr.round() as i64;
            let nl = layer as i64 + xi.round() as i64;
            if nl < 1
                || nl > layers as i64
                || nc < BORDER as i64
                || nc >= (w - BORDER) as i64
                || nr < BORDER as i64
                || nr >= (h - BORDER) as i64
            {
                return Ok(None);
            }
            (c, r, layer) = (nc as usize, nr as usize, nl as usize);
        }
        if !converged {
            return Ok(None);
        }
        if r + 1 >= rows {
            return Err(NotReady);
        }
        let (d, hm, v) = derivs(layer, r, c);
        let t = d[0] * xc + d[1] * xr + d[2] * xi;
        let contrast = v * img_scale + t * 0.5;
        if contrast.abs() * (layers as f32) < p.contrast_threshold {
            return Ok(None);
        }
        let (dxx, dyy, dxy) = (hm[0][0], hm[1][1], hm[0][1]);
        let tr = dxx + dyy;
        let det = dxx * dyy - dxy * dxy;
        let e = p.edge_threshold;
        if det <= 0.0 || tr * tr * e >= (e + 1.0) * (e + 1.0) * det {
            return Ok(None);
        }
        Ok(Some(Extremum {
            octave: o,
            r,
            c,
            layer,
            xr,
            xc,
            xi,
            contrast,
        }))
    }

    /// The dominant orientations of a refined extremum; one keypoint each.
    fn orient(&mut self, e: Extremum) {
        let o = e.octave;
        let p = &self.params;
        let layers = p.octave_layers as f32;
        let first: i32 = if p.upsample { -1 } else { 0 };
        let octave_scale = (1u32 << o) as f32;
        // in octave pixels: σ of the keypoint's level, interpolated
        let scl_octv = p.sigma * 2f32.powf((e.layer as f32 + e.xi) / layers);
        let size = scl_octv * octave_scale * 2.0;
        let radius = ((ORI_RADIUS * scl_octv).round() as usize).min(MAX_ORI_RADIUS);
        let sigma_w = ORI_SIG_FCTR * scl_octv;
        let (w, h) = self.pyramid.dims[o];
        let level = o * self.pyramid.levels + e.layer;
        let g = self.grads.window(
            &self.pyramid.gauss[level],
            o,
            e.layer,
            (w, h),
            (e.r, e.c),
            radius,
        );
        let mut weights = [0f32; ORI_ROW];
        let expf_scale = -1.0 / (2.0 * sigma_w * sigma_w);
        // symmetric about the centre: half the exponentials
        for d in 0..=radius {
            let v = ((d * d) as f32 * expf_scale).exp();
            (weights[radius + d], weights[radius - d]) = (v, v);
        }
        let raw = orientation_votes(g, (w, h), (e.r, e.c), radius, &weights);
        let n = ORI_BINS;
        let mut hist = [0f32; ORI_BINS];
        for i in 0..n {
            let at = |d: isize| raw[(i as isize + d).rem_euclid(n as isize) as usize];
            hist[i] = (at(-2) + at(2)) * (1.0 / 16.0)
                + (at(-1) + at(1)) * (4.0 / 16.0)
                + at(0) * (6.0 / 16.0);
        }
        let omax = hist.iter().cloned().fold(0.0f32, f32::max);
        let thr = omax * ORI_PEAK_RATIO;
        let unscale = if p.upsample { 0.5 } else { 1.0 };
        for j in 0..n {
            let l = if j > 0 { j - 1 } else { n - 1 };
            let r2 = if j < n - 1 { j + 1 } else { 0 };
            if hist[j] > hist[l] && hist[j] > hist[r2] && hist[j] >= thr {
                let mut bin =
                    j as f32 + 0.5 * (hist[l] - hist[r2]) / (hist[l] - 2.0 * hist[j] + hist[r2]);
                if bin < 0.0 {
                    bin += n as f32;
                } else if bin >= n as f32 {
                    bin -= n as f32;
                }
                let mut angle = 360.0 - (360.0 / n as f32) * bin;
                if (angle - 360.0).abs() < f32::EPSILON {
                    angle = 0.0;
                }
                if self.candidates.len() == self.candidates.capacity() {
                    self.overflow += 1;
                    continue;
                }
                self.candidates.push(Keypoint {
                    x: (e.c as f32 + e.xc) * octave_scale * unscale,
                    y: (e.r as f32 + e.xr) * octave_scale * unscale,
                    size: size * unscale,
                    angle,
                    response: e.contrast.abs(),
                    octave: o as i32 + first,
                    layer: e.layer as u32,
                });
            }
        }
    }
}

crate::simd::dispatch! {
    /// The raw 36-bin orientation histogram of the window of `radius` round `(r, c)`, each
    /// sample's magnitude weighted by `weights[i] · weights[j]`.
    fn orientation_votes(
        g: &LevelGradients,
        dims: (usize, usize),
        at: (usize, usize),
        radius: usize,
        weights: &[f32; ORI_ROW],
    ) -> [f32; ORI_BINS] {
        let ((w, h), (r, c)) = (dims, at);
        // per row: the samples' bins and weighted magnitudes in whole vectors, then their
        // votes into one of four histograms in turn (`simd::sum4`)
        let mut raws = [[0f32; ORI_BINS]; 4];
        let mut bins = [0u32; ORI_ROW];
        let mut votes = [0f32; ORI_ROW];
        let (r0, c0) = (r as isize, c as isize);
        let rad = radius as isize;
        // columns 1..=w−2 of the window: gradients are zero on the border
        let j0 = (-rad).max(1 - c0);
        let j1 = rad.min(w as isize - 2 - c0);
        if j1 >= j0 {
            let n = (j1 - j0 + 1) as usize;
            let wj = &weights[(j0 + rad) as usize..(j0 + rad) as usize + n];
            for i in -rad..=rad {
                let y = r0 + i;
                if y <= 0 || y >= h as isize - 1 {
                    continue;
                }
                let k0 = y as usize * w + (c0 + j0) as usize;
                let (mags, oris) = (&g.mag[k0..k0 + n], &g.ori[k0..k0 + n]);
                let wi = weights[(i + rad) as usize];
                for t in 0..n {
                    // round half up: the angle is never negative
                    // SAFETY: ori is in [0, 360), so the product is in [0.5, 36.5)
                    let b = unsafe {
                        ((ORI_BINS as f32 / 360.0) * oris[t] + 0.5).to_int_unchecked::<u32>()
                    };
                    bins[t] = if b >= ORI_BINS as u32 {
                        b - ORI_BINS as u32
                    } else {
                        b
                    };
                    votes[t] = wi * wj[t] * mags[t];
                }
                for (t, (&b, &v)) in bins[..n].iter().zip(&votes[..n]).enumerate() {
                    raws[t & 3][b as usize] += v;
                }
            }
        }
        crate::simd::sum4(&raws)
    }
}

crate::simd::dispatch! {
    /// `hi[i]` and `lo[i]`: the largest and smallest DoG sample of the 3×3 around column
    /// `i + 1`, the DoG being `above − below`: rows y − 1, y, y + 1 of two Gaussian levels,
    /// with one extra sample at each end (`col_hi` and `col_lo` hold the three rows'
    /// reduction, `hi.len() + 2`).
    fn window3(
        below: [&[f32]; 3],
        above: [&[f32]; 3],
        col_hi: &mut [f32],
        col_lo: &mut [f32],
        hi: &mut [f32],
        lo: &mut [f32],
    ) {
        let n = hi.len();
        let (col_hi, col_lo) = (&mut col_hi[..n + 2], &mut col_lo[..n + 2]);
        let (below, above) = (
            below.map(|row| &row[..n + 2]),
            above.map(|row| &row[..n + 2]),
        );
        for i in 0..n + 2 {
            let (a, b, c) = (
                above[0][i] - below[0][i],
                above[1][i] - below[1][i],
                above[2][i] - below[2][i],
            );
            col_hi[i] = max(max(a, b), c);
            col_lo[i] = min(min(a, b), c);
        }
        let lo = &mut lo[..n];
        for i in 0..n {
            hi[i] = max(max(col_hi[i], col_hi[i + 1]), col_hi[i + 2]);
            lo[i] = min(min(col_lo[i], col_lo[i + 1]), col_lo[i + 2]);
        }
    }
}

// plain compares (no NaN handling: the DoG is finite), one vmaxps / vminps each
#[inline(always)]
fn max(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

#[inline(always)]
fn min(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

crate::simd::dispatch! {
    /// `mask[i]` = 1 where the DoG sample `centre[1][i] − centre[0][i]` is above `threshold`
    /// in magnitude and, by sign, no smaller (or no larger) than its 26 neighbours: `his`
    /// and `los` are the 3×3 maxima and minima ([`window3`]) of the layer below, its own and
    /// the one above. Its own window holds the centre, so `v ≥ max` ⇔ no neighbour is above
    /// `v`.
    fn extrema(
        centre: [&[f32]; 2],
        his: [&[f32]; 3],
        los: [&[f32]; 3],
        threshold: f32,
        mask: &mut [u8],
    ) {
        let n = mask.len();
        let (below, above) = (&centre[0][..n], &centre[1][..n]);
        let (his, los) = (his.map(|r| &r[..n]), los.map(|r| &r[..n]));
        for i in 0..n {
            let v = above[i] - below[i];
            let hi = max(max(his[0][i], his[1][i]), his[2][i]);
            let lo = min(min(los[0][i], los[1][i]), los[2][i]);
            let keep = (v > threshold && v >= hi) | (v < -threshold && v <= lo);
            mask[i] = keep as u8;
        }
    }
}

/// Solves the 3×3 system `m x = b` (Gaussian elimination, partial pivoting); `None` when
/// singular.
fn solve3(m: [[f32; 3]; 3], b: [f32; 3]) -> Option<[f32; 3]> {
    let mut a = [[0f64; 4]; 3];
    for i in 0..3 {
        for j in 0..3 {
            a[i][j] = m[i][j] as f64;
        }
        a[i][3] = b[i] as f64;
    }
    for col in 0..3 {
        let piv = (col..3).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[piv][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, piv);
        for row in 0..3 {
            if row != col {
                let f = a[row][col] / a[col][col];
                for k in col..4 {
                    a[row][k] -= f * a[col][k];
                }
            }
        }
    }
    Some([
        (a[0][3] / a[0][0]) as f32,
        (a[1][3] / a[1][1]) as f32,
        (a[2][3] / a[2][2]) as f32,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(w: usize, h: usize, cx: f32, cy: f32, sigma: f32) -> Vec<u8> {
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let d2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                img[y * w + x] = (40.0 + 180.0 * (-d2 / (2.0 * sigma * sigma)).exp()) as u8;
            }
        }
        img
    }

    /// A bright Gaussian blob is one keypoint at its centre, its size growing with the blob.
    #[test]
    fn a_blob_is_found_where_it_is_at_its_scale() {
        let (w, h) = (96, 96);
        let mut sizes = Vec::new();
        for sigma in [3.0f32, 6.0] {
            let img = blob(w, h, 47.3, 50.6, sigma);
            let params = Params::default();
            let mut d = Detector::new(params, w, h);
            let mut f = Features::for_params(&params);
            d.detect(&img, &mut f);
            let best = f
                .keypoints
                .iter()
                .max_by(|a, b| a.response.total_cmp(&b.response))
                .expect("a keypoint");
            assert!(
                (best.x - 47.3).abs() < 0.5 && (best.y - 50.6).abs() < 0.5,
                "σ {sigma}: at ({}, {})",
                best.x,
                best.y
            );
            // the scale-normalised Laplacian of a Gaussian blob of σ peaks at scale σ; a
            // keypoint's size is twice its scale
            let scale = best.size / 2.0;
            assert!(
                scale > 0.7 * sigma && scale < 1.4 * sigma,
                "σ {sigma}: size {}",
                best.size
            );
            sizes.push(best.size);
        }
        assert!(sizes[1] > 1.6 * sizes[0], "{sizes:?}");
    }

    #[test]
    fn a_flat_image_has_no_keypoints_and_the_cap_holds() {
        let params = Params {
            max_features: 5,
            ..Params::default()
        };
        let mut d = Detector::new(params, 64, 64);
        let mut f = Features::for_params(&params);
        d.detect(&vec![128u8; 64 * 64], &mut f);
        assert!(f.is_empty());
        // a checkerboard of blobs: many keypoints, five kept, the strongest
        let mut img = vec![60u8; 64 * 64];
        for by in 0..4 {
            for bx in 0..4 {
                let b = blob(64, 64, 8.0 + bx as f32 * 16.0, 8.0 + by as f32 * 16.0, 2.0);
                for (p, q) in img.iter_mut().zip(&b) {
                    *p = (*p).max(*q);
                }
            }
        }
        d.detect(&img, &mut f);
        assert_eq!(f.len(), 5);
        assert_eq!(f.descriptors.len(), 5);
        assert!(f.keypoints.capacity() == 5);
    }

    /// A `w × h` grey image of crossed sines (`frequency` in x and y) and seeded noise: a
    /// few dozen features at the default parameters.
    fn textured(w: usize, h: usize, seed: u64, frequency: (f32, f32)) -> Vec<u8> {
        let mut rng = crate::rng::Rng::new(seed);
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let v = 120.0 + 60.0 * (x * frequency.0).sin() * (y * frequency.1).cos();
                (v + (rng.next_u64() % 40) as f32).min(255.0) as u8
            })
            .collect()
    }

    /// Every build of the kernels (AVX-512, AVX2 + FMA, portable: one CPU runs them all)
    /// finds the same features, to the rounding of fused against separate multiply-adds.
    #[test]
    fn every_simd_build_finds_the_same_features() {
        let (w, h) = (96usize, 80usize);
        let img = textured(w, h, 33, (0.27, 0.19));
        let params = Params::default();
        let run = |tier| {
            crate::simd::with_tier(tier, || {
                let mut d = Detector::new(params, w, h);
                let mut f = Features::for_params(&params);
                d.detect(&img, &mut f);
                f
            })
        };
        let best = run(crate::simd::Tier::Avx512);
        assert!(best.len() > 20, "the case has features: {}", best.len());
        for tier in [crate::simd::Tier::Avx2, crate::simd::Tier::Portable] {
            let f = run(tier);
            // each keypoint of one build has its twin in the other: the same octave and
            // layer, within a hundredth of a pixel, descriptors within a few units
            let twins = f
                .keypoints
                .iter()
                .zip(&f.descriptors)
                .filter(|(k, d)| {
                    best.keypoints.iter().zip(&best.descriptors).any(|(b, e)| {
                        (k.octave, k.layer) == (b.octave, b.layer)
                            && (k.x - b.x).abs() < 0.01
                            && (k.y - b.y).abs() < 0.01
                            && d.iter().zip(e).all(|(u, v)| (u - v).abs() <= 2.0)
                    })
                })
                .count();
            assert!(
                twins * 100 >= 98 * f.len().max(best.len()),
                "{tier:?}: {twins} twins of {} and {} features",
                f.len(),
                best.len()
            );
        }
    }

    /// Rows tested while the octave is built and rows tested after it (when the pending
    /// pixels overflow their buffer) give the same features.
    #[test]
    fn an_overflowing_pending_buffer_gives_the_same_features() {
        let (w, h) = (96usize, 80usize);
        let img = textured(w, h, 21, (0.31, 0.23));
        let params = Params::default();
        let mut whole = Detector::new(params, w, h);
        let mut f = Features::for_params(&params);
        whole.detect(&img, &mut f);
        // room for one row's worst case only: most rows are tested after their octave
        let mut small = Detector::new(params, w, h);
        small.pending = VecDeque::with_capacity(params.octave_layers * 2 * w);
        let mut g = Features::for_params(&params);
        small.detect(&img, &mut g);
        assert!(f.len() > 20, "the case has features: {}", f.len());
        assert_eq!(f.keypoints, g.keypoints);
        assert_eq!(f.descriptors, g.descriptors);
    }

    /// With a cap of four, the keypoints kept are those of the strongest blobs, wherever the
    /// scan met them (the extrema are oriented strongest first).
    #[test]
    fn the_cap_keeps_the_strongest_blobs() {
        let (w, h) = (64usize, 64usize);
        let mut img = vec![60u8; w * h];
        let mut centres = Vec::new();
        for k in 0..16 {
            // the strongest blobs at the bottom of the image, scanned last
            let (bx, by) = (k % 4, k / 4);
            let (cx, cy) = (8.0 + bx as f32 * 16.0, 8.0 + by as f32 * 16.0);
            let amp = 20.0 + 10.0 * k as f32;
            for y in 0..h {
                for x in 0..w {
                    let d2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                    let v = 60.0 + amp * (-d2 / (2.0 * 2.0 * 2.0)).exp();
                    let p = &mut img[y * w + x];
                    *p = (*p).max(v as u8);
                }
            }
            centres.push((cx, cy));
        }
        let params = Params {
            max_features: 4,
            ..Params::default()
        };
        let mut d = Detector::new(params, w, h);
        let mut f = Features::for_params(&params);
        d.detect(&img, &mut f);
        assert_eq!(f.len(), 4);
        for kp in &f.keypoints {
            let nearest = (0..16)
                .min_by(|&a, &b| {
                    let da = (kp.x - centres[a].0).hypot(kp.y - centres[a].1);
                    let db = (kp.x - centres[b].0).hypot(kp.y - centres[b].1);
                    da.total_cmp(&db)
                })
                .unwrap();
            assert!(
                nearest >= 12,
                "a keypoint of blob {nearest} at ({}, {})",
                kp.x,
                kp.y
            );
        }
    }

    /// Past its capacity the detector holds the strongest extrema, not the first found.
    #[test]
    fn a_full_buffer_keeps_the_strongest_extrema() {
        let mut d = Detector::new(Params::default(), 32, 32);
        let cap = d.extrema.capacity();
        let mut rng = crate::rng::Rng::new(9);
        let mut all: Vec<f32> = (0..cap + 1000)
            .map(|_| (rng.next_u64() % 100_000) as f32 / 100.0)
            .collect();
        for (k, &contrast) in all.iter().enumerate() {
            d.keep(Extremum {
                octave: 0,
                r: k,
                c: 0,
                layer: 1,
                xr: 0.0,
                xc: 0.0,
                xi: 0.0,
                contrast: if k % 2 == 0 { contrast } else { -contrast },
            });
        }
        assert_eq!(d.overflow, 1000);
        let mut held: Vec<f32> = d.extrema.iter().map(|w| w.0.response()).collect();
        held.sort_by(|a, b| b.total_cmp(a));
        all.sort_by(|a, b| b.total_cmp(a));
        assert_eq!(held, all[..cap]);
    }

    /// The separable, vectorised 26-neighbour test against the plain one on a noisy 3-layer stack with
    /// plateaus (ties keep a pixel, as in OpenCV).
    #[test]
    fn the_extremum_mask_is_the_26_neighbour_test() {
        let (w, h, n) = (40usize, 5usize, 38usize);
        let mut rng = crate::rng::Rng::new(5);
        let layers: Vec<Vec<f32>> = (0..3)
            .map(|_| {
                (0..w * h)
                    .map(|_| ((rng.next_u64() % 9) as f32 - 4.0) * 1.5)
                    .collect()
            })
            .collect();
        // Gaussian levels whose differences are the layers (exactly: small multiples of 1.5)
        let mut gauss = vec![vec![0f32; w * h]];
        for l in 0..3 {
            let next: Vec<f32> = gauss[l]
                .iter()
                .zip(&layers[l])
                .map(|(g, d)| g + d)
                .collect();
            gauss.push(next);
        }
        let threshold = 1.0;
        let mut found = 0;
        for r in 1..h - 1 {
            let rows = |l: usize| [r - 1, r, r + 1].map(|y| &gauss[l][y * w..(y + 1) * w]);
            let (mut his, mut los) = (vec![vec![0.0; n]; 3], vec![vec![0.0; n]; 3]);
            let (mut col_hi, mut col_lo) = (vec![0.0; n + 2], vec![0.0; n + 2]);
            for l in 0..3 {
                window3(
                    rows(l),
                    rows(l + 1),
                    &mut col_hi,
                    &mut col_lo,
                    &mut his[l],
                    &mut los[l],
                );
            }
            let mut mask = vec![0u8; n];
            let (his, los) = (
                [0, 1, 2].map(|l| &his[l][..]),
                [0, 1, 2].map(|l| &los[l][..]),
            );
            let centre = [1, 2].map(|l| &gauss[l][r * w + 1..r * w + 1 + n]);
            extrema(centre, his, los, threshold, &mut mask);
            for i in 0..n {
                let v = layers[1][r * w + i + 1];
                let mut hi = true;
                let mut lo = true;
                for l in 0..3 {
                    for dy in 0..3 {
                        for dx in 0..3 {
                            let u = layers[l][(r + dy - 1) * w + i + dx];
                            hi &= u <= v;
                            lo &= u >= v;
                        }
                    }
                }
                let want = (v > threshold && hi) || (v < -threshold && lo);
                assert_eq!(mask[i] == 1, want, "row {r}, sample {i}");
                found += want as usize;
            }
        }
        assert!(found > 0, "the case has extrema to find");
    }

    #[test]
    fn solve3_solves() {
        let x = solve3(
            [[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]],
            [3.0, 5.0, 5.0],
        )
        .unwrap();
        for (got, want) in x.iter().zip([1.0, 1.0, 1.0]) {
            assert!((got - want).abs() < 1e-5);
        }
        assert!(solve3(
            [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]],
            [1.0; 3]
        )
        .is_none());
    }
}

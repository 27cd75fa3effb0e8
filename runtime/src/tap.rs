//! A tap on the loop for viewers and recorders: what a tick saw and did, copied into slots
//! allocated up front and handed to a thread beside the loop.
//!
//! The tick side never blocks and never allocates: it takes a free slot if one is there
//! (`try_recv` on a bounded channel), copies only what is due (the image every
//! `image_every`-th frame and every keyframe), and hands the slot on (`try_send`; the channel
//! holds every slot, so this cannot fail). With no free slot — the viewer fell behind — the
//! tick's record is dropped and counted. The consumer gives each slot back after use.

use crate::agents::{Policy, TopDown};
use crate::onboard::TickOutcome;
use crate::reward::Score;
use crossbeam_channel::{bounded, Receiver, Sender};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use vantage_sim_bridge::wire::{FrameView, Intrinsics};

/// What one tick saw and did.
#[derive(Debug, Clone)]
pub struct TickRecord {
    /// The loop's tick count (1 for the first tick).
    pub tick: u64,
    /// What the tick did, its telemetry record (stage times, flags, counters) included.
    pub outcome: TickOutcome,
    /// `rgb` (and `depth_mm`, when the frame had depth) hold this tick's frame.
    pub has_image: bool,
    pub has_depth: bool,
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// The frame's capture time on the source's clock.
    pub capture_timestamp_ns: u64,
    pub rgb: Vec<u8>,
    pub depth_mm: Vec<u16>,
    /// `map` holds the agent's top-down map (every `map_every`-th tick, when it has one).
    pub has_map: bool,
    pub map: TopDown,
}

impl TickRecord {
    fn with_capacity(pixels: usize, map_cells: usize) -> Self {
        TickRecord {
            tick: 0,
            outcome: TickOutcome::default(),
            has_image: false,
            has_depth: false,
            width: 0,
            height: 0,
            intrinsics: Intrinsics {
                fx: 0.0,
                fy: 0.0,
                cx: 0.0,
                cy: 0.0,
            },
            capture_timestamp_ns: 0,
            rgb: Vec::with_capacity(pixels * 3),
            depth_mm: Vec::with_capacity(pixels),
            has_map: false,
            map: TopDown::with_side((map_cells as f64).sqrt().ceil() as usize),
        }
    }
}

/// Counts shared by both ends.
#[derive(Debug, Default)]
pub struct TapCounts {
    /// Records handed to the consumer.
    pub records: AtomicU64,
    /// Ticks whose record was dropped: no free slot.
    pub dropped: AtomicU64,
    /// Records that carried an image.
    pub images: AtomicU64,
    /// Frames due for an image that did not get one (no slot, or larger than the slots).
    pub images_dropped: AtomicU64,
}

/// A snapshot of [`TapCounts`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct TapStats {
    pub records: u64,
    pub dropped: u64,
    pub images: u64,
    pub images_dropped: u64,
}

impl TapCounts {
    pub fn snapshot(&self) -> TapStats {
        TapStats {
            records: self.records.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            images: self.images.load(Ordering::Relaxed),
            images_dropped: self.images_dropped.load(Ordering::Relaxed),
        }
    }
}

/// How much the tap copies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TapConfig {
    /// Slots allocated up front: how far the consumer may fall behind before records drop.
    pub slots: usize,
    /// The largest frame copied, pixels (larger frames keep their scalars only).
    pub max_pixels: usize,
    /// Copy the image of every n-th frame (keyframes always); 0 copies none.
    pub image_every: u32,
    /// Copy the agent's top-down map every n-th tick; 0 never.
    pub map_every: u32,
    /// The largest agent map copied, cells (the frontier grid's, by default).
    pub map_cells: usize,
}

impl TapConfig {
    pub fn for_frames(width: u32, height: u32) -> Self {
        let grid = crate::agents::FrontierConfig::default();
        let side = (2.0 * grid.half_extent_m / grid.cell_m).ceil() as usize;
        TapConfig {
            slots: 16,
            max_pixels: (width * height) as usize,
            image_every: 1,
            map_every: 10,
            map_cells: side * side,
        }
    }
}

/// The tick's end.
pub struct Tap {
    free: Receiver<Box<TickRecord>>,
    full: Sender<Box<TickRecord>>,
    /// The slot this tick is filling (taken in `frame`, sent in `tick`).
    current: Option<Box<TickRecord>>,
    /// `frame` ran this tick but found no slot.
    missed: bool,
    frames: u64,
    ticks: u64,
    config: TapConfig,
    counts: Arc<TapCounts>,
}

/// The consumer's end.
pub struct TapReceiver {
    full: Receiver<Box<TickRecord>>,
    free: Sender<Box<TickRecord>>,
    pub counts: Arc<TapCounts>,
}

/// A tap and its receiver, every slot allocated now.
pub fn tap(config: TapConfig) -> (Tap, TapReceiver) {
    let slots = config.slots.max(1);
    let (free_tx, free_rx) = bounded(slots);
    let (full_tx, full_rx) = bounded(slots);
    for _ in 0..slots {
        free_tx
            .send(Box::new(TickRecord::with_capacity(
                config.max_pixels,
                config.map_cells,
            )))
            .expect("the channel holds every slot");
    }
    let counts = Arc::new(TapCounts::default());
    (
        Tap {
            free: free_rx,
            full: full_tx,
            current: None,
            missed: false,
            frames: 0,
            ticks: 0,
            config,
            counts: counts.clone(),
        },
        TapReceiver {
            full: full_rx,
            free: free_tx,
            counts,
        },
    )
}

impl Tap {
    fn slot(&mut self) -> Option<&mut TickRecord> {
        if self.current.is_none() && !self.missed {
            match self.free.try_recv() {
                Ok(mut s) => {
                    s.has_image = false;
                    s.has_depth = false;
                    s.has_map = false;
                    self.current = Some(s);
                }
                Err(_) => self.missed = true,
            }
        }
        self.current.as_deref_mut()
    }

    /// Inside the tick (its `on_frame`): the accepted frame and its score.
    pub fn frame(&mut self, frame: &FrameView, score: &Score) {
        self.frames += 1;
        let every = self.config.image_every as u64;
        let due = score.keyframe || (every > 0 && (self.frames - 1).is_multiple_of(every));
        let h = frame.header;
        let pixels = (h.width * h.height) as usize;
        let fits = pixels <= self.config.max_pixels;
        if due && !fits {
            self.counts.images_dropped.fetch_add(1, Ordering::Relaxed);
        }
        let Some(s) = self.slot() else {
            if due && fits {
                self.counts.images_dropped.fetch_add(1, Ordering::Relaxed);
            }
            return;
        };
        s.width = h.width;
        s.height = h.height;
        s.intrinsics = h.intrinsics;
        s.capture_timestamp_ns = h.capture_timestamp_ns;
        if !(due && fits) {
            return;
        }
        // within capacity: these never reallocate
        s.rgb.clear();
        s.rgb.extend_from_slice(frame.rgb);
        s.has_image = true;
        if let Some(d) = frame.depth_mm {
            s.depth_mm.clear();
            s.depth_mm.extend_from_slice(d);
            s.has_depth = true;
        }
    }

    /// After the tick, before [`Tap::tick`]: the agent's top-down map, every `map_every`-th
    /// tick (a bounded copy into the slot's preallocated map).
    pub fn agent(&mut self, policy: &dyn Policy) {
        let every = self.config.map_every as u64;
        if every == 0 || !self.ticks.is_multiple_of(every) {
            return;
        }
        if let Some(s) = self.slot() {
            s.has_map = policy.top_down(&mut s.map);
        }
    }

    /// After the tick: what it did. Hands the record to the consumer (or counts the drop).
    pub fn tick(&mut self, tick: u64, outcome: &TickOutcome) {
        self.ticks += 1;
        let Some(s) = self.slot() else {
            self.missed = false;
            self.counts.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        };
        s.tick = tick;
        s.outcome = *outcome;
        let image = s.has_image;
        let slot = self.current.take().expect("slot() returned it");
        self.missed = false;
        // the full channel has room for every slot, so this does not fail while the
        // receiver lives; without one, the record is simply gone
        let c = &self.counts;
        if self.full.try_send(slot).is_ok() {
            c.records.fetch_add(1, Ordering::Relaxed);
            c.images.fetch_add(image as u64, Ordering::Relaxed);
        } else {
            c.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// What [`TapReceiver::recv_timeout`] got.
#[derive(Debug)]
pub enum Received {
    Record(Box<TickRecord>),
    /// Nothing within the timeout.
    Nothing,
    /// The tap is gone and every record was received.
    Closed,
}

impl TapReceiver {
    /// The next record, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: std::time::Duration) -> Received {
        match self.full.recv_timeout(timeout) {
            Ok(r) => Received::Record(r),
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => Received::Nothing,
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => Received::Closed,
        }
    }

    /// Gives a slot back for the tick to fill again.
    pub fn recycle(&self, slot: Box<TickRecord>) {
        let _ = self.free.try_send(slot);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vantage_sim_bridge::wire::FrameHeader;

    fn header(w: u32, h: u32) -> FrameHeader {
        FrameHeader {
            width: w,
            height: h,
            ..FrameHeader::default()
        }
    }

    #[test]
    fn copies_due_images_and_counts_what_it_drops() {
        let (mut tap, rx) = tap(TapConfig {
            slots: 2,
            max_pixels: 4,
            image_every: 2,
            map_every: 0,
            map_cells: 0,
        });
        let h = header(2, 2);
        let rgb = [7u8; 12];
        let depth = [1000u16; 4];
        let frame = FrameView {
            header: &h,
            rgb: &rgb,
            depth_mm: Some(&depth),
        };
        let plain = Score::default();
        // two ticks fill both slots: frame 1 is due, frame 2 is not
        for t in 1..=2 {
            tap.frame(&frame, &plain);
            tap.tick(t, &TickOutcome::default());
        }
        // no slot left: the third tick (a keyframe, so due) is dropped and counted
        let key = Score {
            keyframe: true,
            ..Score::default()
        };
        tap.frame(&frame, &key);
        tap.tick(3, &TickOutcome::default());
        let next = || match rx.recv_timeout(std::time::Duration::ZERO) {
            Received::Record(r) => Some(r),
            _ => None,
        };
        let a = next().unwrap();
        assert_eq!((a.tick, a.has_image, a.has_depth), (1, true, true));
        assert_eq!(a.rgb, rgb);
        let b = next().unwrap();
        assert_eq!((b.tick, b.has_image), (2, false));
        assert!(next().is_none());
        rx.recycle(a);
        // a stale tick (no frame) still records its scalars
        tap.tick(4, &TickOutcome::default());
        let c = next().unwrap();
        assert_eq!((c.tick, c.has_image), (4, false));
        // a frame larger than the slots keeps its scalars only
        rx.recycle(b);
        let big = header(3, 3);
        let frame = FrameView {
            header: &big,
            rgb: &[0; 27],
            depth_mm: None,
        };
        tap.frame(&frame, &key);
        tap.tick(5, &TickOutcome::default());
        let d = next().unwrap();
        assert_eq!((d.tick, d.has_image, d.width), (5, false, 3));
        assert_eq!(
            rx.counts.snapshot(),
            TapStats {
                records: 4,
                dropped: 1,
                images: 1,
                images_dropped: 2,
            }
        );
        assert_eq!(d.rgb.capacity(), 12, "slots never grow");
        drop(tap);
        assert!(matches!(
            rx.recv_timeout(std::time::Duration::ZERO),
            Received::Closed
        ));
    }
}

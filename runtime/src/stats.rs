//! Stage latencies in preallocated HDR histograms, and their summary.

use hdrhistogram::Histogram;
use serde::Serialize;

/// What the loop times: its four stages in tick order, the whole tick, and the latency from a
/// frame's capture timestamp to the action decided on it (all decisions, and those whose
/// frame found the agent ready).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Capture,
    Inference,
    Reward,
    Publish,
    Tick,
    FrameToAction,
    /// `FrameToAction` of the decisions whose frame found the agent ready (no primitive
    /// running, or one ended by the frame's capture): the loop's own latency, without a
    /// wait for a motion to end.
    FrameToActionReady,
}

impl Stage {
    pub const ALL: [Stage; 7] = [
        Stage::Capture,
        Stage::Inference,
        Stage::Reward,
        Stage::Publish,
        Stage::Tick,
        Stage::FrameToAction,
        Stage::FrameToActionReady,
    ];

    /// The name in tables, JSON and telemetry.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Capture => "capture",
            Stage::Inference => "inference",
            Stage::Reward => "reward",
            Stage::Publish => "publish",
            Stage::Tick => "tick",
            Stage::FrameToAction => "frame_to_action",
            Stage::FrameToActionReady => "frame_to_action_ready",
        }
    }
}

pub struct StageHistograms {
    hist: [Histogram<u64>; 7],
}

#[derive(Debug, Clone, Serialize)]
pub struct StageSummary {
    pub stage: &'static str,
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    /// Log-2 buckets: (upper bound µs, count), from 1 µs to the largest value recorded.
    pub histogram: Vec<[f64; 2]>,
}

impl StageHistograms {
    pub fn new() -> Self {
        // 1 ns .. 60 s at 3 significant digits: allocated once, here
        let h = || Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds");
        StageHistograms {
            hist: [h(), h(), h(), h(), h(), h(), h()],
        }
    }

    /// Records `ns` for `stage`; saturates instead of failing.
    pub fn record(&mut self, stage: Stage, ns: u64) {
        self.hist[stage as usize].saturating_record(ns.max(1));
    }

    pub fn clear(&mut self) {
        for h in &mut self.hist {
            h.reset();
        }
    }

    pub fn summary(&self) -> Vec<StageSummary> {
        Stage::ALL
            .iter()
            .zip(&self.hist)
            .map(|(&stage, h)| StageSummary {
                stage: stage.name(),
                count: h.len(),
                p50_us: h.value_at_quantile(0.5) as f64 / 1e3,
                p99_us: h.value_at_quantile(0.99) as f64 / 1e3,
                p999_us: h.value_at_quantile(0.999) as f64 / 1e3,
                max_us: h.max() as f64 / 1e3,
                histogram: if h.is_empty() {
                    Vec::new()
                } else {
                    h.iter_log(1_000, 2.0)
                        .map(|v| {
                            [
                                v.value_iterated_to() as f64 / 1e3,
                                v.count_since_last_iteration() as f64,
                            ]
                        })
                        .collect()
                },
            })
            .collect()
    }
}

impl Default for StageHistograms {
    fn default() -> Self {
        Self::new()
    }
}

pub fn table(rows: &[StageSummary]) -> String {
    let mut s = format!(
        "{:<21} {:>8} {:>10} {:>10} {:>10} {:>10}\n",
        "stage", "count", "p50 µs", "p99 µs", "p99.9 µs", "max µs"
    );
    for r in rows {
        s += &format!(
            "{:<21} {:>8} {:>10.1} {:>10.1} {:>10.1} {:>10.1}\n",
            r.stage, r.count, r.p50_us, r.p99_us, r.p999_us, r.max_us
        );
    }
    s
}

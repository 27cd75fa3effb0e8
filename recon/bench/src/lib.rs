//! The mapper's speed benchmark on its own — `vantage bench mapper` runs the same code — so a
//! machine with a real GPU can run it from one small binary (`scripts/gpu-mapper-bench`).

pub mod mapper;

use serde::Serialize;

/// Summary of repeated timings, milliseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Timing {
    pub runs: usize,
    pub mean_ms: f64,
    pub p50_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
}

impl Timing {
    pub fn of(mut samples_ms: Vec<f64>) -> Timing {
        samples_ms.sort_by(|a, b| a.total_cmp(b));
        let n = samples_ms.len().max(1);
        Timing {
            runs: samples_ms.len(),
            mean_ms: samples_ms.iter().sum::<f64>() / n as f64,
            p50_ms: samples_ms.get(samples_ms.len() / 2).copied().unwrap_or(0.0),
            min_ms: samples_ms.first().copied().unwrap_or(0.0),
            max_ms: samples_ms.last().copied().unwrap_or(0.0),
        }
    }
}

/// CPU model and core count, for the record.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{cpu}, {cores} cores")
}

/// Parses a benchmark row `SIZExGAUSSIANS` (e.g. `128x20000`).
pub fn parse_row(s: &str) -> Result<(u32, usize), String> {
    let bad = || format!("row {s:?}: expected SIZExGAUSSIANS, e.g. 128x20000");
    let (size, n) = s.split_once('x').ok_or_else(bad)?;
    let size: u32 = size.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if size == 0 || n == 0 {
        return Err(bad());
    }
    Ok((size, n))
}

#[cfg(test)]
mod tests {
    #[test]
    fn rows_parse_and_bad_ones_say_what_was_expected() {
        assert_eq!(super::parse_row("128x20000"), Ok((128, 20000)));
        let e = super::parse_row("128:20000").unwrap_err();
        assert!(e.contains("SIZExGAUSSIANS"), "{e}");
        assert!(super::parse_row("0x5").is_err());
    }
}

//! What every long-running command does at the terminal: stop cleanly on SIGINT/SIGTERM and
//! show its progress in one style.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A flag that SIGINT and SIGTERM set; the command checks it between units of work, so what
/// is complete is kept (a checkpoint, a results row, a report).
pub fn stop_on_signal() -> Result<Arc<AtomicBool>, ctrlc::Error> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))?;
    Ok(stop)
}

/// A bar counting `units` (e.g. "steps", "runs"); its length is set by the work once known.
pub fn progress_bar(units: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(0);
    let template =
        format!("{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {units} ({{per_sec}}, eta {{eta}}) {{msg}}");
    if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

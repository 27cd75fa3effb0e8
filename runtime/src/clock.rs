//! Injected time: `RealClock` (CLOCK_MONOTONIC, absolute deadlines) on a robot, `SimClock`
//! (virtual, stepped by the caller) in training and tests.

use vantage_sim_bridge::wire::{monotonic_ns, ClockDomain};

pub trait Clock {
    fn now_ns(&self) -> u64;
    /// Blocks (real) or advances (virtual) until `deadline_ns`; returns at once if past.
    fn sleep_until(&mut self, deadline_ns: u64);
    fn domain(&self) -> ClockDomain;
}

/// `CLOCK_MONOTONIC`; sleeps to 100 µs before the deadline, then spins the rest.
#[derive(Debug, Default, Clone, Copy)]
pub struct RealClock {
    pub spin_ns: u64,
}

impl RealClock {
    pub fn new() -> Self {
        RealClock { spin_ns: 100_000 }
    }
}

impl Clock for RealClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        let now = monotonic_ns();
        if deadline_ns > now + self.spin_ns {
            std::thread::sleep(std::time::Duration::from_nanos(
                deadline_ns - now - self.spin_ns,
            ));
        }
        while monotonic_ns() < deadline_ns {
            std::hint::spin_loop();
        }
    }
    fn domain(&self) -> ClockDomain {
        ClockDomain::Monotonic
    }
}

/// Virtual time: `sleep_until` jumps to the deadline; `advance` models work taking time.
#[derive(Debug, Default, Clone, Copy)]
pub struct SimClock {
    pub now_ns: u64,
}

impl SimClock {
    pub fn advance(&mut self, ns: u64) {
        self.now_ns += ns;
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.now_ns
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        self.now_ns = self.now_ns.max(deadline_ns);
    }
    fn domain(&self) -> ClockDomain {
        ClockDomain::Virtual
    }
}

/// Absolute-deadline pacing: `next += period`; a tick that starts after its deadline is a
/// miss (with its overrun), and the schedule resynchronises to the next period boundary
/// instead of bursting to catch up.
#[derive(Debug, Clone, Copy)]
pub struct FixedRate {
    pub period_ns: u64,
    next_ns: u64,
    pub misses: u64,
    pub worst_overrun_ns: u64,
}

impl FixedRate {
    pub fn new(period_ns: u64, start_ns: u64) -> Self {
        FixedRate {
            period_ns,
            next_ns: start_ns + period_ns,
            misses: 0,
            worst_overrun_ns: 0,
        }
    }

    /// Waits for the next deadline. Returns the overrun when the deadline had already passed.
    pub fn wait<C: Clock>(&mut self, clock: &mut C) -> Option<u64> {
        let now = clock.now_ns();
        if now > self.next_ns {
            let overrun = now - self.next_ns;
            self.misses += 1;
            self.worst_overrun_ns = self.worst_overrun_ns.max(overrun);
            let skipped = overrun / self.period_ns + 1;
            self.next_ns += skipped * self.period_ns;
            clock.sleep_until(self.next_ns);
            self.next_ns += self.period_ns;
            return Some(overrun);
        }
        clock.sleep_until(self.next_ns);
        self.next_ns += self.period_ns;
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_rate_counts_misses_and_resynchronises_without_bursting() {
        let mut clock = SimClock::default();
        let mut rate = FixedRate::new(100, 0);
        assert_eq!(rate.wait(&mut clock), None);
        assert_eq!(clock.now_ns, 100);
        clock.advance(30); // work shorter than a period
        assert_eq!(rate.wait(&mut clock), None);
        assert_eq!(clock.now_ns, 200);
        clock.advance(250); // a tick that overran by 2.5 periods
        assert_eq!(rate.wait(&mut clock), Some(150));
        // resynchronised to the next boundary (500), not three quick ticks at 300, 400, 500
        assert_eq!(clock.now_ns, 500);
        assert_eq!(rate.wait(&mut clock), None);
        assert_eq!(clock.now_ns, 600);
        assert_eq!(rate.misses, 1);
        assert_eq!(rate.worst_overrun_ns, 150);
    }
}

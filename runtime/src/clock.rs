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

/// Fixed-rate pacing locked to the camera ([`FixedRate::wait_for_frame`]): the tick starts
/// when the source signals a frame, so an action waits for capture and inference only, not
/// for a phase of the loop's own. The period stays the bound (a tick no later than
/// `LOCKED_DEADLINE` periods after a frame-started one, one period after a timer-started
/// one, so a source that never signals is paced by the timer alone) and the accounting
/// stays: one tick per period, a start after the deadline is a miss with its overrun, and
/// the schedule restarts from a late tick instead of bursting to catch up.
#[derive(Debug, Clone, Copy)]
pub struct FixedRate {
    pub period_ns: u64,
    next_ns: u64,
    /// The earliest a frame event may start the next tick: events before it are frames that
    /// came faster than the loop's rate, left queued for the next tick to take the newest.
    open_ns: u64,
    pub misses: u64,
    pub worst_overrun_ns: u64,
    /// Ticks started by a frame event, and by the period timer.
    pub frame_wakes: u64,
    pub timer_wakes: u64,
}

/// What started a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The camera signalled a frame.
    Frame,
    /// The period ran out without a frame event (a stale tick, or a source that never
    /// signals).
    Timer,
    /// The previous tick ran past this one's deadline (a miss): it starts at once.
    Late,
}

/// After a frame-started tick at `t`, a frame event opens the next tick from
/// `t + OPEN × period`: a camera faster than the loop still gets one tick per period.
const LOCKED_OPEN: f64 = 0.75;
/// ... and the period timer starts it at `t + DEADLINE × period` if no frame came: a frame
/// a little late (jitter) keeps the lock instead of a stale tick just before it.
const LOCKED_DEADLINE: f64 = 1.25;

/// Frame notifications from the camera source, as the pacer sees them.
pub trait FrameEvents<C: Clock> {
    /// Forgets the notifications already raised (frames that came before the tick's
    /// window opened; they stay queued, and the next tick takes the newest).
    fn discard(&mut self, now_ns: u64);
    /// Waits until a frame is signalled (true) or `deadline_ns` passes (false).
    fn wait_until(&mut self, clock: &mut C, deadline_ns: u64) -> bool;
}

impl FixedRate {
    pub fn new(period_ns: u64, start_ns: u64) -> Self {
        FixedRate {
            period_ns,
            next_ns: start_ns + period_ns,
            open_ns: start_ns,
            misses: 0,
            worst_overrun_ns: 0,
            frame_wakes: 0,
            timer_wakes: 0,
        }
    }

    /// Whether `now` is after the deadline; counts the miss and its overrun.
    fn late(&mut self, now: u64) -> bool {
        if now <= self.next_ns {
            return false;
        }
        self.misses += 1;
        self.worst_overrun_ns = self.worst_overrun_ns.max(now - self.next_ns);
        true
    }

    /// Waits for the camera's next frame event, or the deadline; see the type's notes.
    pub fn wait_for_frame<C: Clock>(
        &mut self,
        clock: &mut C,
        events: &mut impl FrameEvents<C>,
    ) -> Wake {
        let now = clock.now_ns();
        if self.late(now) {
            // start at once on what is queued; the schedule restarts from here (no burst)
            events.discard(now);
            self.schedule(now, Wake::Late);
            return Wake::Late;
        }
        if now < self.open_ns {
            clock.sleep_until(self.open_ns);
            events.discard(clock.now_ns());
        }
        let deadline = self.next_ns;
        let wake = if events.wait_until(clock, deadline) {
            self.frame_wakes += 1;
            Wake::Frame
        } else {
            clock.sleep_until(deadline);
            self.timer_wakes += 1;
            Wake::Timer
        };
        self.schedule(clock.now_ns(), wake);
        wake
    }

    /// The next tick's window after one that started at `t`.
    fn schedule(&mut self, t: u64, wake: Wake) {
        let period = self.period_ns as f64;
        match wake {
            Wake::Frame | Wake::Late => {
                self.open_ns = t + (LOCKED_OPEN * period) as u64;
                self.next_ns = t + (LOCKED_DEADLINE * period) as u64;
            }
            // nothing came: any frame from now on starts the next tick (so a source of the
            // loop's rate locks whatever its phase), the timer one period on
            Wake::Timer => {
                self.open_ns = t;
                self.next_ns = t + self.period_ns;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A virtual camera for tests: frame notifications at given virtual times.
    struct ScheduledEvents {
        /// Notification times, ascending.
        at_ns: Vec<u64>,
        next: usize,
    }

    impl ScheduledEvents {
        fn new(at_ns: Vec<u64>) -> Self {
            ScheduledEvents { at_ns, next: 0 }
        }

        /// Takes every notification raised by `t` (as a listener collects all pending ones).
        fn take_until(&mut self, t: u64) -> bool {
            let before = self.next;
            while self.at_ns.get(self.next).is_some_and(|&at| at <= t) {
                self.next += 1;
            }
            self.next > before
        }
    }

    impl FrameEvents<SimClock> for ScheduledEvents {
        fn discard(&mut self, now_ns: u64) {
            self.take_until(now_ns);
        }
        fn wait_until(&mut self, clock: &mut SimClock, deadline_ns: u64) -> bool {
            if self.take_until(clock.now_ns) {
                return true;
            }
            match self.at_ns.get(self.next) {
                Some(&at) if at <= deadline_ns => {
                    clock.sleep_until(at);
                    self.take_until(at)
                }
                _ => {
                    clock.sleep_until(deadline_ns);
                    false
                }
            }
        }
    }

    /// Ticks of a loop at `period` against frame notifications at `events`, each tick
    /// taking `work` ns: (start time, wake) per tick.
    fn locked(
        period: u64,
        events: Vec<u64>,
        work: u64,
        ticks: usize,
    ) -> (Vec<(u64, Wake)>, FixedRate) {
        let mut clock = SimClock::default();
        let mut rate = FixedRate::new(period, 0);
        let mut events = ScheduledEvents::new(events);
        let mut out = Vec::new();
        for _ in 0..ticks {
            let wake = rate.wait_for_frame(&mut clock, &mut events);
            out.push((clock.now_ns, wake));
            clock.advance(work);
        }
        (out, rate)
    }

    #[test]
    fn a_camera_of_the_loops_rate_starts_every_tick_whatever_its_phase() {
        // camera at 100 ns from phase 37, with ±5 jitter; loop at 100 ns
        let frames: Vec<u64> = (0..50)
            .map(|k| 37 + 100 * k + [0, 5, 0, 3, 1][k as usize % 5])
            .collect();
        let (ticks, rate) = locked(100, frames.clone(), 10, 50);
        // the first tick waits for the first frame, then every tick starts on its frame
        for (k, &(t, wake)) in ticks.iter().enumerate() {
            assert_eq!(wake, Wake::Frame, "tick {k}");
            assert_eq!(t, frames[k], "tick {k} starts when its frame lands");
        }
        assert_eq!(
            (rate.misses, rate.frame_wakes, rate.timer_wakes),
            (0, 50, 0)
        );
    }

    #[test]
    fn a_faster_camera_still_gets_one_tick_per_period() {
        // camera at 3x the loop's rate
        let frames: Vec<u64> = (0..400).map(|k| 5 + 33 * k).collect();
        let (ticks, rate) = locked(100, frames.clone(), 10, 100);
        let first = ticks[0].0;
        let last = ticks[99].0;
        // 99 intervals of about one period each (a frame grid of 33 ns: within 1/3 period)
        let mean = (last - first) as f64 / 99.0;
        assert!((mean - 100.0).abs() < 34.0, "mean interval {mean}");
        for w in ticks.windows(2) {
            assert!(
                w[1].0 - w[0].0 >= 75,
                "ticks {:?} closer than the window",
                w
            );
        }
        assert!(ticks
            .iter()
            .all(|&(t, w)| w == Wake::Frame && frames.contains(&t)));
        assert_eq!(rate.misses, 0);
    }

    #[test]
    fn a_source_that_never_signals_falls_back_to_the_period_timer() {
        let (ticks, rate) = locked(100, Vec::new(), 10, 5);
        let starts: Vec<u64> = ticks.iter().map(|t| t.0).collect();
        assert_eq!(starts, [100, 200, 300, 400, 500]);
        assert!(ticks.iter().all(|t| t.1 == Wake::Timer));
        assert_eq!((rate.frame_wakes, rate.timer_wakes, rate.misses), (0, 5, 0));
    }

    #[test]
    fn a_silent_gap_times_out_and_the_returning_camera_locks_at_once() {
        // frames every 100 from 50, none between 350 and 790, then back at another phase
        let mut frames: Vec<u64> = (0..4).map(|k| 50 + 100 * k).collect();
        frames.extend((0..5).map(|k| 790 + 100 * k));
        let (ticks, _) = locked(100, frames, 10, 10);
        let expect = [
            (50, Wake::Frame),
            (150, Wake::Frame),
            (250, Wake::Frame),
            (350, Wake::Frame),
            (475, Wake::Timer), // 1.25 periods after the last frame-started tick
            (575, Wake::Timer),
            (675, Wake::Timer),
            (775, Wake::Timer),
            (790, Wake::Frame), // the first frame back starts a tick at once
            (890, Wake::Frame),
        ];
        assert_eq!(ticks, expect);
    }

    #[test]
    fn an_overrun_is_a_miss_and_no_burst_follows() {
        let frames: Vec<u64> = (0..20).map(|k| 10 + 100 * k).collect();
        let mut clock = SimClock::default();
        let mut rate = FixedRate::new(100, 0);
        let mut events = ScheduledEvents::new(frames);
        assert_eq!(rate.wait_for_frame(&mut clock, &mut events), Wake::Frame);
        assert_eq!(clock.now_ns, 10);
        clock.advance(300); // a tick that overran by 1.75 periods past its deadline (135)
        assert_eq!(rate.wait_for_frame(&mut clock, &mut events), Wake::Late);
        assert_eq!(clock.now_ns, 310);
        assert_eq!((rate.misses, rate.worst_overrun_ns), (1, 175));
        // the frames of 110..310 are not caught up: the next tick is a period on, on a frame
        assert_eq!(rate.wait_for_frame(&mut clock, &mut events), Wake::Frame);
        assert_eq!(clock.now_ns, 410);
        assert_eq!(rate.misses, 1);
    }
}

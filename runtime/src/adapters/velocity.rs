//! Motion primitives as velocity commands for a motor controller: a primitive becomes a
//! constant (linear, angular) velocity for as long as it takes to cover its distance or
//! angle at the configured speeds, and the command drops to zero by itself when the
//! action's time-to-live runs out first — a runtime that stops talking stops the robot.

use vantage_sim_bridge::wire::{Action, Primitive};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Speeds {
    pub linear_mps: f32,
    pub angular_rad_s: f32,
    /// What one primitive covers (Habitat's defaults: 0.25 m, 10°).
    pub forward_m: f32,
    pub turn_rad: f32,
}

impl Default for Speeds {
    fn default() -> Self {
        Speeds {
            linear_mps: 0.5,
            angular_rad_s: 45f32.to_radians(),
            forward_m: 0.25,
            turn_rad: 10f32.to_radians(),
        }
    }
}

/// A velocity command: forward m/s, yaw rate rad/s (positive turns left).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    pub linear_mps: f32,
    pub angular_rad_s: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Idle,
    Moving,
    /// The primitive covered its distance or angle.
    Done,
    /// The action's time-to-live ran out before it did.
    Expired,
}

/// The primitive being executed.
#[derive(Debug, Clone, Copy)]
pub struct Executor {
    pub speeds: Speeds,
    twist: Twist,
    started_ns: u64,
    duration_ns: u64,
    expires_ns: Option<u64>,
    pub action_sequence: Option<u64>,
}

impl Executor {
    pub fn new(speeds: Speeds) -> Self {
        Executor {
            speeds,
            twist: Twist::default(),
            started_ns: 0,
            duration_ns: 0,
            expires_ns: None,
            action_sequence: None,
        }
    }

    /// Starts `action` at `now_ns` (pre-empting any running one). An undecodable action is
    /// refused (the caller answers it `Rejected`) and stops the robot.
    pub fn start(&mut self, action: &Action, now_ns: u64) -> Result<(), String> {
        let p = match action.decode() {
            Ok(p) => p,
            Err(e) => {
                self.twist = Twist::default();
                self.action_sequence = None;
                return Err(e.to_string());
            }
        };
        let s = self.speeds;
        let (twist, seconds) = match p {
            Primitive::MoveForward => (
                Twist {
                    linear_mps: s.linear_mps,
                    angular_rad_s: 0.0,
                },
                s.forward_m / s.linear_mps,
            ),
            Primitive::TurnLeft => (
                Twist {
                    linear_mps: 0.0,
                    angular_rad_s: s.angular_rad_s,
                },
                s.turn_rad / s.angular_rad_s,
            ),
            Primitive::TurnRight => (
                Twist {
                    linear_mps: 0.0,
                    angular_rad_s: -s.angular_rad_s,
                },
                s.turn_rad / s.angular_rad_s,
            ),
            Primitive::Stop => (Twist::default(), 0.0),
        };
        self.twist = twist;
        self.started_ns = now_ns;
        self.duration_ns = (seconds as f64 * 1e9) as u64;
        self.expires_ns = (action.time_to_live_ns > 0)
            .then(|| action.timestamp_ns.saturating_add(action.time_to_live_ns));
        self.action_sequence = Some(action.sequence);
        Ok(())
    }

    /// The command to send at `now_ns` and the phase of the running primitive.
    pub fn command(&mut self, now_ns: u64) -> (Twist, Phase) {
        if self.action_sequence.is_none() {
            return (Twist::default(), Phase::Idle);
        }
        if self.expires_ns.is_some_and(|e| now_ns > e)
            && now_ns < self.started_ns + self.duration_ns
        {
            self.twist = Twist::default();
            self.action_sequence = None;
            return (Twist::default(), Phase::Expired);
        }
        if now_ns >= self.started_ns + self.duration_ns {
            self.twist = Twist::default();
            self.action_sequence = None;
            return (Twist::default(), Phase::Done);
        }
        (self.twist, Phase::Moving)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_run_their_course_and_expire_without_the_runtime() {
        let mut ex = Executor::new(Speeds::default());
        let a = Action::new(1, Primitive::MoveForward, 1, 0);
        ex.start(&a, 0).unwrap();
        let (t, p) = ex.command(100_000_000);
        assert_eq!((t.linear_mps, p), (0.5, Phase::Moving));
        // 0.25 m at 0.5 m/s: done after 0.5 s
        assert_eq!(ex.command(500_000_000).1, Phase::Done);
        assert_eq!(ex.command(600_000_000), (Twist::default(), Phase::Idle));
        let mut left = Action::new(2, Primitive::TurnLeft, 2, 1_000_000_000);
        left.time_to_live_ns = 100_000_000;
        ex.start(&left, 1_000_000_000).unwrap();
        assert!(ex.command(1_050_000_000).0.angular_rad_s > 0.0);
        // 10° at 45°/s takes 222 ms; the 100 ms time-to-live stops it first
        assert_eq!(
            ex.command(1_150_000_000),
            (Twist::default(), Phase::Expired)
        );
        let mut bad = Action::new(3, Primitive::MoveForward, 3, 0);
        bad.primitive = 99;
        assert!(ex.start(&bad, 0).is_err());
        assert_eq!(ex.command(1).1, Phase::Idle);
    }
}

//! Odometry poses by timestamp: a frame's pose is interpolated between the two poses around
//! its capture time (linear in position, slerp in rotation), or none when the nearest pose is
//! farther than `max_gap_ns` away (the frame then goes out with `pose_quality = Invalid`).

use glam::{Quat, Vec3};
use vantage_sim_bridge::wire::Pose;

#[derive(Debug, thiserror::Error)]
pub enum PoseFileError {
    #[error("{path} line {line}: {message}; expected `t_ns x y z qx qy qz qw` (world_from_camera, metres, y up, OpenCV camera axes)")]
    Line {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// A timestamp: integer nanoseconds, or seconds with a decimal point (TUM RGB-D's
/// `1305031102.175304`).
pub fn parse_timestamp_ns(s: &str) -> Option<u64> {
    if s.contains('.') {
        let v: f64 = s.parse().ok()?;
        (v.is_finite() && v >= 0.0).then(|| (v * 1e9).round() as u64)
    } else {
        s.parse().ok()
    }
}

#[derive(Debug, Clone, Default)]
pub struct PoseTrack {
    /// (timestamp ns, pose), sorted by time.
    poses: Vec<(u64, Pose)>,
    pub max_gap_ns: u64,
}

impl PoseTrack {
    pub fn new(max_gap_ns: u64) -> Self {
        PoseTrack {
            poses: Vec::new(),
            max_gap_ns,
        }
    }

    /// Adds a pose (out-of-order timestamps are placed where they belong).
    pub fn push(&mut self, t_ns: u64, pose: Pose) {
        let i = self.poses.partition_point(|(t, _)| *t <= t_ns);
        self.poses.insert(i, (t_ns, pose));
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Parses whitespace- or comma-separated lines `t_ns x y z qx qy qz qw` (`#` comments).
    pub fn parse(text: &str, path: &str, max_gap_ns: u64) -> Result<Self, PoseFileError> {
        let mut track = PoseTrack::new(max_gap_ns);
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |message: String| PoseFileError::Line {
                path: path.to_string(),
                line: i + 1,
                message,
            };
            let f: Vec<&str> = line
                .split(|c: char| c == ',' || c.is_whitespace())
                .filter(|s| !s.is_empty())
                .collect();
            if f.len() != 8 {
                return Err(err(format!("{} fields", f.len())));
            }
            let t = parse_timestamp_ns(f[0]).ok_or_else(|| err(format!("timestamp {:?}", f[0])))?;
            let v: Vec<f32> = f[1..]
                .iter()
                .map(|s| s.parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|_| err("a number does not parse".into()))?;
            let pose = Pose::from_glam(
                Vec3::new(v[0], v[1], v[2]),
                Quat::from_xyzw(v[3], v[4], v[5], v[6]).normalize(),
            );
            pose.validate()
                .map_err(|e| err(format!("invalid pose: {e}")))?;
            track.push(t, pose);
        }
        Ok(track)
    }

    pub fn load(path: &std::path::Path, max_gap_ns: u64) -> Result<Self, PoseFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| PoseFileError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string(), max_gap_ns)
    }

    /// The pose at `t_ns`, or None when no pose lies within `max_gap_ns` on both sides
    /// (or on the one side at the ends of the track).
    pub fn at(&self, t_ns: u64) -> Option<Pose> {
        let i = self.poses.partition_point(|(t, _)| *t <= t_ns);
        let before = i.checked_sub(1).map(|j| self.poses[j]);
        let after = self.poses.get(i).copied();
        let near = |t: u64| t.abs_diff(t_ns) <= self.max_gap_ns;
        match (before, after) {
            (Some((ta, a)), Some((tb, b))) if near(ta) && near(tb) => {
                let s = (t_ns - ta) as f32 / (tb - ta).max(1) as f32;
                Some(Pose::from_glam(
                    a.translation().lerp(b.translation(), s),
                    a.rotation().slerp(b.rotation(), s).normalize(),
                ))
            }
            (Some((ta, a)), _) if near(ta) => Some(a),
            (_, Some((tb, b))) if near(tb) => Some(b),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_poses_and_refuses_gaps() {
        let text = "# t x y z qx qy qz qw\n\
            1000,0,1.5,0, 0,0,0,1\n\
            3000 2 1.5 0 0 0.7071068 0 0.7071068\n";
        let track = PoseTrack::parse(text, "odom.txt", 1500).unwrap();
        let mid = track.at(2000).unwrap();
        assert!(mid.translation().distance(Vec3::new(1.0, 1.5, 0.0)) < 1e-5);
        let half = Quat::from_rotation_y(std::f32::consts::FRAC_PI_4);
        assert!(mid.rotation().angle_between(half) < 1e-4);
        assert_eq!(
            track.at(1000).unwrap().translation(),
            Vec3::new(0.0, 1.5, 0.0)
        );
        assert!(
            track.at(4400).is_some(),
            "within the gap after the last pose"
        );
        assert!(track.at(5000).is_none(), "too far from any pose");
        let tum = PoseTrack::parse("1305031102.5 0 0 0 0 0 0 1\n", "tum.txt", 1).unwrap();
        assert!(tum.at(1_305_031_102_500_000_000).is_some());
        let e = PoseTrack::parse("1 2 3\n", "odom.txt", 1)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("odom.txt line 1") && e.contains("3 fields"),
            "{e}"
        );
    }
}

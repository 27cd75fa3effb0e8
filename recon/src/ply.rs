//! The standard 3DGS `.ply` layout (binary little-endian: x, y, z, nx, ny, nz, f_dc_0..2,
//! f_rest_*, opacity, scale_0..2, rot_0..3 with rot_0 = w), as splat viewers and trainers
//! read it. Stored values are the unconstrained ones (log-scale, opacity logit, SH).

use crate::gaussians::Gaussians;
use glam::Vec3;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PlyError {
    #[error("not a binary little-endian PLY: {0}")]
    Format(String),
    #[error("PLY lacks the property {0:?} of the 3DGS layout")]
    Missing(&'static str),
    #[error("PLY data ends early: {0} vertices declared")]
    Truncated(usize),
    #[error("PLY holds {got} Gaussians, more than the capacity {capacity}")]
    Capacity { got: usize, capacity: usize },
}

const PROPS: [&str; 17] = [
    "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1",
    "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
];

pub fn write(g: &Gaussians) -> Vec<u8> {
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\n",
        g.len()
    )
    .into_bytes();
    for p in PROPS {
        out.extend_from_slice(format!("property float {p}\n").as_bytes());
    }
    out.extend_from_slice(b"end_header\n");
    for i in 0..g.len() {
        let r = g.rotations[i];
        let values = [
            g.means[i].x,
            g.means[i].y,
            g.means[i].z,
            0.0,
            0.0,
            0.0,
            g.sh_dc[i].x,
            g.sh_dc[i].y,
            g.sh_dc[i].z,
            g.opacity_logits[i],
            g.log_scales[i].x,
            g.log_scales[i].y,
            g.log_scales[i].z,
            r[3],
            r[0],
            r[1],
            r[2],
        ];
        for v in values {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Reads any binary little-endian PLY with float properties that include the 3DGS ones
/// (extra properties such as `f_rest_*` are skipped).
pub fn read(bytes: &[u8], capacity: usize) -> Result<Gaussians, PlyError> {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .ok_or_else(|| PlyError::Format("no end_header".into()))?;
    let header = std::str::from_utf8(&bytes[..end])
        .map_err(|_| PlyError::Format("header is not text".into()))?;
    let mut lines = header.lines();
    if lines.next() != Some("ply") {
        return Err(PlyError::Format("missing magic".into()));
    }
    let (mut count, mut props) = (None, Vec::new());
    for line in lines {
        let parts: Vec<&str> = line.split_whitespace().collect();
        match parts.as_slice() {
            ["format", "binary_little_endian", _] => {}
            ["format", other, ..] => return Err(PlyError::Format(format!("format {other}"))),
            ["element", "vertex", n] => {
                count = Some(
                    n.parse::<usize>()
                        .map_err(|_| PlyError::Format(format!("vertex count {n}")))?,
                )
            }
            ["property", "float", name] => props.push(name.to_string()),
            ["property", ty, name] => {
                return Err(PlyError::Format(format!(
                    "property {name} is {ty}, not float"
                )))
            }
            _ => {}
        }
    }
    let n = count.ok_or_else(|| PlyError::Format("no vertex element".into()))?;
    if n > capacity {
        return Err(PlyError::Capacity { got: n, capacity });
    }
    let col = |name: &'static str| {
        props
            .iter()
            .position(|p| p == name)
            .ok_or(PlyError::Missing(name))
    };
    let idx: Vec<usize> = PROPS.iter().map(|p| col(p)).collect::<Result<_, _>>()?;
    let stride = props.len() * 4;
    let data = &bytes[end + 11..];
    if data.len() < n * stride {
        return Err(PlyError::Truncated(n));
    }
    let mut g = Gaussians::with_capacity(capacity);
    for v in 0..n {
        let f = |k: usize| {
            let o = v * stride + idx[k] * 4;
            f32::from_le_bytes([data[o], data[o + 1], data[o + 2], data[o + 3]])
        };
        g.means.push(Vec3::new(f(0), f(1), f(2)));
        g.sh_dc.push(Vec3::new(f(6), f(7), f(8)));
        g.opacity_logits.push(f(9));
        g.log_scales.push(Vec3::new(f(10), f(11), f(12)));
        g.rotations.push([f(14), f(15), f(16), f(13)]);
    }
    Ok(g)
}

//! The standard 3DGS `.ply` layout (binary little-endian: x, y, z, nx, ny, nz, f_dc_0..2,
//! f_rest_*, opacity, scale_0..2, rot_0..3 with rot_0 = w), as splat viewers and trainers
//! read it. Stored values are the unconstrained ones (log-scale, opacity logit, SH). The
//! `f_rest_*` count gives the SH degree (0, 9, 24 or 45 properties for degrees 0–3), channel
//! major as 3DGS writes them: `f_rest_{c · R + k}` is coefficient `k + 1` of channel `c`, `R`
//! the coefficients per channel beyond band 0.

use crate::gaussians::Gaussians;
use crate::sh::ShDegree;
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
    #[error("PLY has {0} f_rest_* properties; the 3DGS layout has 0, 9, 24 or 45 (SH degree 0-3)")]
    ShRest(usize),
}

const HEAD: [&str; 9] = [
    "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
];
const TAIL: [&str; 8] = [
    "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
];

pub fn write(g: &Gaussians) -> Vec<u8> {
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\n",
        g.len()
    )
    .into_bytes();
    let rest = g.sh_degree.rest();
    let names = HEAD
        .iter()
        .map(|p| p.to_string())
        .chain((0..3 * rest).map(|k| format!("f_rest_{k}")))
        .chain(TAIL.iter().map(|p| p.to_string()));
    for p in names {
        out.extend_from_slice(format!("property float {p}\n").as_bytes());
    }
    out.extend_from_slice(b"end_header\n");
    for i in 0..g.len() {
        let r = g.rotations[i];
        let head = [
            g.means[i].x,
            g.means[i].y,
            g.means[i].z,
            0.0,
            0.0,
            0.0,
            g.sh_dc[i].x,
            g.sh_dc[i].y,
            g.sh_dc[i].z,
        ];
        let f_rest = (0..3).flat_map(|c| (0..rest).map(move |k| g.sh_rest[i][k][c]));
        let tail = [
            g.opacity_logits[i],
            g.log_scales[i].x,
            g.log_scales[i].y,
            g.log_scales[i].z,
            r[3],
            r[0],
            r[1],
            r[2],
        ];
        for v in head.into_iter().chain(f_rest).chain(tail) {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Reads any binary little-endian PLY with float properties that include the 3DGS ones
/// (other extra properties are skipped); the SH degree follows from the `f_rest_*` count.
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
    let idx: Vec<usize> = HEAD
        .iter()
        .chain(&TAIL)
        .map(|p| col(p))
        .collect::<Result<_, _>>()?;
    let rest_count = props.iter().filter(|p| p.starts_with("f_rest_")).count();
    let degree = ShDegree::from_rest(rest_count / 3)
        .filter(|_| rest_count % 3 == 0)
        .ok_or(PlyError::ShRest(rest_count))?;
    let rest = degree.rest();
    let rest_idx: Vec<usize> = (0..3 * rest)
        .map(|k| {
            props
                .iter()
                .position(|p| *p == format!("f_rest_{k}"))
                .ok_or(PlyError::ShRest(rest_count))
        })
        .collect::<Result<_, _>>()?;
    let stride = props.len() * 4;
    let data = &bytes[end + 11..];
    if data.len() < n * stride {
        return Err(PlyError::Truncated(n));
    }
    let mut g = Gaussians::with_sh_degree(capacity, degree);
    for v in 0..n {
        let at = |column: usize| {
            let o = v * stride + column * 4;
            f32::from_le_bytes([data[o], data[o + 1], data[o + 2], data[o + 3]])
        };
        let f = |k: usize| at(idx[k]);
        let mut sh_rest = [Vec3::ZERO; crate::sh::MAX_REST];
        for (c, channel) in rest_idx.chunks(rest.max(1)).enumerate() {
            for (k, &column) in channel.iter().enumerate() {
                sh_rest[k][c] = at(column);
            }
        }
        g.sh_rest.push(sh_rest);
        g.means.push(Vec3::new(f(0), f(1), f(2)));
        g.sh_dc.push(Vec3::new(f(6), f(7), f(8)));
        g.opacity_logits.push(f(9));
        g.log_scales.push(Vec3::new(f(10), f(11), f(12)));
        g.rotations.push([f(14), f(15), f(16), f(13)]);
    }
    Ok(g)
}

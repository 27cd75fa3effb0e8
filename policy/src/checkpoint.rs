//! Checkpoints: `<stem>.safetensors` (weights, [`Arch::params`] names) and `<stem>.json`
//! (architecture, observation settings, training metadata and the weights file's checksum,
//! so a JSON never describes another save's weights). Both written atomically (temp file,
//! then rename), weights first.
//!
//! [`load`] reads the weights with the `safetensors` crate alone, so the robot's build needs
//! no candle; [`save`] (feature `train`) writes them through candle, as training holds them.

use crate::{Arch, PolicyError, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
#[cfg(feature = "train")]
use {
    candle_core::{Device, Tensor},
    std::collections::HashMap,
};

pub const FORMAT: &str = "vantage-policy/1";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    pub format: String,
    pub arch: Arch,
    /// FNV-1a 64 of the safetensors file, hex.
    pub weights_fnv1a64: String,
    /// Free-form: reward, steps, run folder, stage.
    #[serde(default)]
    pub meta: serde_json::Value,
}

/// The pair of files a checkpoint path names: a run folder (its `policy.*`), a `.json`, a
/// `.safetensors`, or a stem.
pub fn paths(path: &Path) -> (PathBuf, PathBuf) {
    let stem = if path.is_dir() {
        path.join("policy")
    } else if matches!(
        path.extension().and_then(|e| e.to_str()),
        Some("json" | "safetensors")
    ) {
        path.with_extension("")
    } else {
        path.to_owned()
    };
    (
        stem.with_extension("safetensors"),
        stem.with_extension("json"),
    )
}

pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PolicyError + '_ {
    move |error| PolicyError::Io {
        path: path.to_owned(),
        error,
    }
}

/// Writes tensors to `path` atomically ([`vantage_files::write_atomic_with`]).
#[cfg(feature = "train")]
pub fn save_tensors_atomic(map: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    vantage_files::write_atomic_with(path, |tmp| {
        candle_core::safetensors::save(map, tmp).map_err(std::io::Error::other)
    })
    .map_err(PolicyError::from)
}

/// Writes bytes to `path` atomically ([`vantage_files::write_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    vantage_files::write_atomic(path, bytes).map_err(PolicyError::from)
}

/// Saves weights (`values` in [`Arch::params`] order) and their description.
#[cfg(feature = "train")]
pub fn save(path: &Path, arch: &Arch, values: &[Vec<f32>], meta: serde_json::Value) -> Result<()> {
    let (weights, json) = paths(path);
    let shapes = arch.params();
    let mut map = HashMap::new();
    for (p, v) in shapes.iter().zip(values) {
        map.insert(
            p.name.clone(),
            Tensor::from_slice(v, p.shape.as_slice(), &Device::Cpu)?,
        );
    }
    save_tensors_atomic(&map, &weights)?;
    let bytes = std::fs::read(&weights).map_err(io(&weights))?;
    let ck = Checkpoint {
        format: FORMAT.into(),
        arch: arch.clone(),
        weights_fnv1a64: format!("{:016x}", fnv1a64(&bytes)),
        meta,
    };
    let text = serde_json::to_string_pretty(&ck).expect("checkpoint serialises");
    write_atomic(&json, text.as_bytes())
}

/// Loads a checkpoint, checking the format, the checksum and every tensor's shape.
pub fn load(path: &Path) -> Result<(Checkpoint, Vec<Vec<f32>>)> {
    let (weights, json) = paths(path);
    let text = std::fs::read_to_string(&json).map_err(io(&json))?;
    let ck: Checkpoint = serde_json::from_str(&text).map_err(|error| PolicyError::Json {
        path: json.clone(),
        error,
    })?;
    if ck.format != FORMAT {
        return Err(PolicyError::Mismatch {
            path: json,
            what: format!("format {:?}, this build reads {FORMAT:?}", ck.format),
        });
    }
    ck.arch.validate()?;
    let bytes = std::fs::read(&weights).map_err(io(&weights))?;
    let sum = format!("{:016x}", fnv1a64(&bytes));
    if sum != ck.weights_fnv1a64 {
        return Err(PolicyError::Mismatch {
            path: weights,
            what: format!(
                "checksum {sum} but {} records {}: the two files come from different saves",
                json.display(),
                ck.weights_fnv1a64
            ),
        });
    }
    let values = read_weights(&weights, &bytes, &ck.arch)?;
    Ok((ck, values))
}

/// The tensors of a safetensors file in [`Arch::params`] order, each checked for its name,
/// shape and dtype (f32, little-endian), with no tensor missing and none left over.
fn read_weights(path: &Path, bytes: &[u8], arch: &Arch) -> Result<Vec<Vec<f32>>> {
    let mismatch = |what: String| PolicyError::Mismatch {
        path: path.to_owned(),
        what,
    };
    let file = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| mismatch(format!("not a safetensors file: {e}")))?;
    let params = arch.params();
    let mut values = Vec::with_capacity(params.len());
    for p in &params {
        let t = file
            .tensor(&p.name)
            .map_err(|_| mismatch(format!("no tensor {:?}", p.name)))?;
        if t.shape() != p.shape.as_slice() {
            return Err(mismatch(format!(
                "{} is {:?}, the architecture in the JSON wants {:?}",
                p.name,
                t.shape(),
                p.shape
            )));
        }
        if t.dtype() != safetensors::Dtype::F32 {
            return Err(mismatch(format!("{} is {:?}, not F32", p.name, t.dtype())));
        }
        values.push(
            t.data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
        );
    }
    if let Some(extra) = file
        .names()
        .into_iter()
        .find(|n| !params.iter().any(|p| p.name == *n))
    {
        return Err(mismatch(format!("unexpected tensor {extra:?}")));
    }
    Ok(values)
}

impl Checkpoint {
    /// An error naming every difference from the architecture the caller runs.
    pub fn expect_arch(&self, path: &Path, want: &Arch) -> Result<()> {
        let a = &self.arch;
        let mut diffs = Vec::new();
        if a.obs != want.obs {
            diffs.push(format!(
                "observation {:?} (the run is configured for {:?})",
                a.obs, want.obs
            ));
        }
        if a.conv_channels != want.conv_channels {
            diffs.push(format!(
                "conv_channels {:?} (configured {:?})",
                a.conv_channels, want.conv_channels
            ));
        }
        if a.hidden != want.hidden {
            diffs.push(format!("hidden {} (configured {})", a.hidden, want.hidden));
        }
        if diffs.is_empty() {
            Ok(())
        } else {
            Err(PolicyError::Mismatch {
                path: path.to_owned(),
                what: format!(
                    "{}; train with matching `policy.net` settings or pick another checkpoint",
                    diffs.join(", ")
                ),
            })
        }
    }
}

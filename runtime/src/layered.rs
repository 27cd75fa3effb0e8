//! The one settings loader, for `vantage run` and every offline command: built-in defaults
//! < the system file (the robot's: `$VANTAGE_CONFIG`, else `/etc/vantage/config.toml` when
//! present) < `--config FILE` < `--set key=value` and flags. Every leaf remembers the layer
//! that set it (`vantage config show`); a key no layer should have is an error naming the
//! file and the nearest valid key, and a key that moved names its new place.

use crate::config::{set_dotted, ConfigError};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A settings type the loader can layer: its defaults name every valid key.
pub trait Settings: Serialize + DeserializeOwned + Default {
    /// Keys that moved: (old key, where it lives now). An old key ending in `.` is a whole
    /// section.
    fn moved() -> Vec<(String, String)> {
        Vec::new()
    }
}

/// The system file's default location.
pub const SYSTEM_CONFIG: &str = "/etc/vantage/config.toml";

/// The system file to read: `$VANTAGE_CONFIG` (which must exist; set but empty means
/// none, which keeps tests hermetic on a machine with the package installed), else
/// [`SYSTEM_CONFIG`] if it exists.
pub fn system_config() -> Result<Option<PathBuf>, ConfigError> {
    if let Some(p) = std::env::var_os("VANTAGE_CONFIG") {
        if p.is_empty() {
            return Ok(None);
        }
        let p = PathBuf::from(p);
        if !p.exists() {
            return Err(ConfigError::Invalid(format!(
                "VANTAGE_CONFIG={} does not exist; unset it or point it at a config file",
                p.display()
            )));
        }
        return Ok(Some(p));
    }
    let p = PathBuf::from(SYSTEM_CONFIG);
    Ok(p.exists().then_some(p))
}

/// The merged settings and the origin of every leaf (`section.key` → origin).
#[derive(Debug, Clone)]
pub struct Layered<T> {
    pub config: T,
    pub origins: BTreeMap<String, String>,
    pub values: BTreeMap<String, toml::Value>,
}

impl<T> Layered<T> {
    /// `key = value  # origin` per leaf, in key order.
    pub fn show(&self) -> String {
        let width = self.values.keys().map(|k| k.len()).max().unwrap_or(0);
        let mut out = String::new();
        for (k, v) in &self.values {
            let origin = self.origins.get(k).map(String::as_str).unwrap_or("default");
            out.push_str(&format!("{k:<width$} = {v:<24} # {origin}\n"));
        }
        out
    }
}

/// Every leaf of `table` under its dotted key (`section.key`), prefixed by `prefix`.
pub fn leaves(prefix: &str, table: &toml::Table, out: &mut BTreeMap<String, toml::Value>) {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(t) => leaves(&key, t, out),
            v => {
                out.insert(key, v.clone());
            }
        }
    }
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + (ca != *cb) as usize).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

/// The valid key nearest to `key`: by the distance of the whole dotted key, with a match
/// on the last segment alone counting as close (a key put in the wrong section).
pub fn nearest<'a>(key: &str, valid: impl Iterator<Item = &'a String>) -> Option<&'a String> {
    let last = key.rsplit('.').next().unwrap_or(key);
    valid.min_by_key(|v| {
        let vl = v.rsplit('.').next().unwrap_or(v);
        edit_distance(key, v).min(edit_distance(last, vl) + 1)
    })
}

/// Where `key` moved to, if it is one of `moved`.
fn moved_to<'a>(key: &str, moved: &'a [(String, String)]) -> Option<&'a str> {
    let exact = moved.iter().find(|(old, _)| old == key);
    let section = || {
        moved
            .iter()
            .find(|(old, _)| old.ends_with('.') && key.starts_with(old.as_str()))
    };
    exact.or_else(section).map(|(_, new)| new.as_str())
}

fn merge(
    values: &mut BTreeMap<String, toml::Value>,
    origins: &mut BTreeMap<String, String>,
    layer: &toml::Table,
    origin: &str,
    moved: &[(String, String)],
) -> Result<(), ConfigError> {
    let mut new = BTreeMap::new();
    leaves("", layer, &mut new);
    for (k, v) in new {
        if let Some(place) = moved_to(&k, moved) {
            return Err(ConfigError::Parse {
                origin: origin.to_string(),
                message: format!("`{k}` has moved: it is now {place}"),
            });
        }
        if !values.contains_key(&k) {
            let hint = nearest(&k, values.keys())
                .map(|n| format!("; did you mean `{n}`?"))
                .unwrap_or_default();
            return Err(ConfigError::Parse {
                origin: origin.to_string(),
                message: format!("unknown key `{k}`{hint} (`vantage config show` lists them all)"),
            });
        }
        values.insert(k.clone(), v);
        origins.insert(k, origin.to_string());
    }
    Ok(())
}

fn read_table(path: &Path) -> Result<toml::Table, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.display().to_string(),
        source,
    })?;
    toml::from_str(&text).map_err(|e| ConfigError::Parse {
        origin: path.display().to_string(),
        message: e.to_string(),
    })
}

fn unflatten(values: &BTreeMap<String, toml::Value>) -> toml::Table {
    let mut root = toml::Table::new();
    for (k, v) in values {
        let parts: Vec<&str> = k.split('.').collect();
        let mut node = &mut root;
        for p in &parts[..parts.len() - 1] {
            node = node
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .expect("a section");
        }
        node.insert(parts[parts.len() - 1].to_string(), v.clone());
    }
    root
}

/// Defaults < `system` < `file` < `overrides` (`section.key=value`). Range checks are the
/// caller's (each settings type has its own `validate`).
pub fn load<T: Settings>(
    system: Option<&Path>,
    file: Option<&Path>,
    overrides: &[String],
) -> Result<Layered<T>, ConfigError> {
    let defaults = toml::Table::try_from(T::default()).expect("the defaults serialise");
    let mut values = BTreeMap::new();
    leaves("", &defaults, &mut values);
    let mut origins = BTreeMap::new();
    let moved = T::moved();
    for (path, kind) in [(system, "system file"), (file, "--config")] {
        if let Some(p) = path {
            merge(
                &mut values,
                &mut origins,
                &read_table(p)?,
                &format!("{kind} {}", p.display()),
                &moved,
            )?;
        }
    }
    for o in overrides {
        let mut t = toml::Table::new();
        set_dotted(&mut t, o)?;
        merge(&mut values, &mut origins, &t, &format!("--set {o}"), &moved)?;
    }
    let config = T::deserialize(toml::Value::Table(unflatten(&values))).map_err(|e| {
        let origin = match (file, overrides.is_empty()) {
            (Some(p), true) => p.display().to_string(),
            (Some(p), false) => format!("{} with command-line overrides", p.display()),
            (None, false) => "the command-line overrides".into(),
            (None, true) => "the merged configuration".into(),
        };
        ConfigError::Parse {
            origin,
            message: e.to_string(),
        }
    })?;
    Ok(Layered {
        config,
        origins,
        values,
    })
}

/// The two flags of every command with layered settings: a TOML file over the defaults,
/// then `--set` on top of it.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct LayerArgs {
    /// TOML file with any of the keys `--print-config` prints (each is documented in the
    /// command's defaults file: runtime/config/vantage.toml, runtime/lab/config/train.toml, …).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Override one setting, `section.key=value` (e.g. `--set policy.kind=frontier`,
    /// `--set ppo.entropy_coef=0`), after --config. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

/// A command's `--set`s and then its named flags as `section.key=value` overrides (a flag
/// wins over a `--set` of the same key).
#[derive(Debug, Clone, Default)]
pub struct Overrides(Vec<String>);

impl Overrides {
    pub fn new(sets: &[String]) -> Self {
        Overrides(sets.to_vec())
    }

    /// `key=v` when the flag was given; numbers and booleans as TOML writes them (`{:?}`
    /// keeps a float's `.0`).
    pub fn value(mut self, key: &str, v: Option<impl std::fmt::Debug>) -> Self {
        if let Some(v) = v {
            self.0.push(format!("{key}={v:?}"));
        }
        self
    }

    /// `key="v"`, quoted as a TOML string, when the flag was given.
    pub fn string(self, key: &str, v: Option<&str>) -> Self {
        self.toml(key, v.map(|s| toml::Value::String(s.to_string())))
    }

    /// `key=v` for any TOML value (an array, a table), when given.
    pub fn toml(mut self, key: &str, v: Option<toml::Value>) -> Self {
        if let Some(v) = v {
            self.0.push(format!("{key}={v}"));
        }
        self
    }

    pub fn into_vec(self) -> Vec<String> {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RunConfig;

    fn load(
        system: Option<&Path>,
        file: Option<&Path>,
        overrides: &[String],
    ) -> Result<Layered<RunConfig>, ConfigError> {
        RunConfig::load(system, file, overrides)
    }

    #[test]
    fn layers_override_in_order_and_remember_origins() {
        let dir = tempfile::tempdir().unwrap();
        let system = dir.path().join("system.toml");
        let file = dir.path().join("robot.toml");
        std::fs::write(&system, "rate_hz = 20.0\n[policy]\nkind = \"frontier\"\n").unwrap();
        std::fs::write(&file, "rate_hz = 30.0\n").unwrap();
        let l = load(Some(&system), Some(&file), &["seconds=5".into()]).unwrap();
        assert_eq!(l.config.rate_hz, 30.0);
        assert_eq!(l.config.seconds, 5.0);
        assert_eq!(l.config.policy.kind, crate::config::PolicyKind::Frontier);
        assert!(l.origins["rate_hz"].contains("robot.toml"));
        assert!(l.origins["policy.kind"].contains("system file"));
        assert!(l.origins["seconds"].contains("--set"));
        let shown = l.show();
        assert!(shown.contains("reward.keyframe.min_inliers"), "{shown}");
        assert!(shown
            .lines()
            .any(|s| s.starts_with("rate_hz") && s.contains("robot.toml")));
    }

    #[test]
    fn unknown_keys_name_the_file_and_the_nearest_key() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("robot.toml");
        std::fs::write(&file, "[reward]\nmin_inlier = 20\n").unwrap();
        let e = load(None, Some(&file), &[]).unwrap_err().to_string();
        assert!(e.contains("robot.toml"), "{e}");
        assert!(e.contains("`reward.min_inlier`"), "{e}");
        assert!(
            e.contains("did you mean `reward.keyframe.min_inliers`"),
            "{e}"
        );
        vantage_testkit::refused(
            load(None, None, &["rate_hx=3".into()]),
            &["did you mean `rate_hz`"],
        );
        assert_eq!(edit_distance("kitten", "sitting"), 3);
    }

    #[test]
    fn moved_keys_name_their_new_place() {
        let e = load(None, None, &["reward.kind=novelty".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`reward.kind` has moved") && e.contains("reward.mix"),
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("old.toml");
        std::fs::write(&file, "[reward]\nworking_width = 64\n").unwrap();
        let e = load(None, Some(&file), &[]).unwrap_err().to_string();
        assert!(
            e.contains("old.toml") && e.contains("reward.sift.working_width"),
            "{e}"
        );
        // the new place loads
        let l = load(None, None, &["reward.sift.working_width=64".into()]).unwrap();
        assert_eq!(l.config.reward.sift.working_width, 64);
        let pair = |a: &str, b: &str| vec![(a.to_string(), b.to_string())];
        assert_eq!(
            moved_to("terms.keyframe.min_inliers", &pair("terms.", "reward.")),
            Some("reward.")
        );
        assert_eq!(moved_to("reward.x", &pair("reward", "reward.mix")), None);
    }

    #[test]
    fn named_flags_follow_the_sets_as_toml() {
        let o = Overrides::new(&["seconds=1.0".to_string()])
            .value("rate_hz", Some(10.0))
            .value("policy.seed", Some(7u64))
            .value("mapper.enabled", None::<bool>)
            .string("prefix", Some("a \"b\""))
            .toml("x", Some(toml::Value::Array(vec![toml::Value::Integer(1)])))
            .into_vec();
        assert_eq!(
            o,
            [
                "seconds=1.0",
                "rate_hz=10.0",
                "policy.seed=7",
                "prefix='a \"b\"'",
                "x=[1]"
            ]
        );
        // the string reads back as given
        let t: toml::Table = o[3].parse().unwrap();
        assert_eq!(t["prefix"].as_str(), Some("a \"b\""));
    }
}

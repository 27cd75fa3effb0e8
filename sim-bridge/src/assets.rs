//! Where vantage finds its data files — scene assets and committed policies — by one rule:
//! `$VANTAGE_ASSETS` if set, else the repository's `assets/` (a checkout, located from this
//! crate's source), else `/usr/share/vantage/assets`, where the `.deb` installs them. The
//! folder above the assets folder is the data root (`policies/` sits there, both in the
//! repository and in `/usr/share/vantage`). A missing asset is an error that names every
//! place looked in, never a silent substitute.

use std::path::{Path, PathBuf};
use thiserror::Error;

/// The environment variable that points at an assets folder (one holding `scenes/`).
pub const ENV: &str = "VANTAGE_ASSETS";
/// Where the `.deb` installs the assets.
pub const INSTALLED: &str = "/usr/share/vantage/assets";

#[derive(Debug, Clone, Error, PartialEq, Eq)]
#[error("{what} not found; looked in {}: set ${ENV} to a folder holding scenes/, or run from a checkout of the repository", .looked.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
pub struct AssetError {
    pub what: String,
    pub looked: Vec<PathBuf>,
}

/// The assets folders to try, in order: `$VANTAGE_ASSETS` alone when it is set.
pub fn candidates() -> Vec<PathBuf> {
    match std::env::var_os(ENV) {
        Some(dir) => vec![PathBuf::from(dir)],
        None => vec![
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets"),
            PathBuf::from(INSTALLED),
        ],
    }
}

/// The first assets folder that exists.
pub fn root() -> Result<PathBuf, AssetError> {
    let looked = candidates();
    looked
        .iter()
        .find(|d| d.is_dir())
        .map(|d| normalise(d))
        .ok_or_else(|| AssetError {
            what: "the assets folder".into(),
            looked,
        })
}

/// An asset by its path inside the assets folder, e.g. `scenes/habitat-chair.glb`.
pub fn find(relative: impl AsRef<Path>) -> Result<PathBuf, AssetError> {
    let relative = relative.as_ref();
    let looked: Vec<PathBuf> = candidates().iter().map(|d| d.join(relative)).collect();
    looked
        .iter()
        .find(|p| p.exists())
        .map(|p| normalise(p))
        .ok_or_else(|| AssetError {
            what: format!("asset {}", relative.display()),
            looked,
        })
}

/// A relative data path (`policies/sift_keyframe_novelty`, `assets/scenes/godot-room.glb`)
/// that does not exist from the working folder, looked up under the data root: so the
/// committed policies and scenes are found from any folder, and from the `.deb`'s
/// `/usr/share/vantage`. Absolute and existing paths come back unchanged.
pub fn resolve(path: &Path) -> PathBuf {
    if path.is_absolute() || path.exists() {
        return path.to_owned();
    }
    candidates()
        .iter()
        .filter_map(|assets| assets.parent().map(|root| root.join(path)))
        .find(|p| p.exists())
        .map(|p| normalise(&p))
        .unwrap_or_else(|| path.to_owned())
}

fn normalise(p: &Path) -> PathBuf {
    p.canonicalize().unwrap_or_else(|_| p.to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_assets_hold_the_scenes() {
        // tests run without $VANTAGE_ASSETS unless a developer set it; either way the
        // procedural furniture must be found
        let chair = find("scenes/habitat-chair.glb").unwrap();
        assert!(chair.is_file(), "{}", chair.display());
        assert!(root()
            .unwrap()
            .join("scenes/LICENSE-habitat-sim.txt")
            .is_file());
    }

    #[test]
    fn a_missing_asset_names_where_it_looked() {
        let e = find("scenes/no-such-thing.glb").unwrap_err();
        let text = e.to_string();
        assert!(text.contains("scenes/no-such-thing.glb"), "{text}");
        assert!(text.contains(ENV), "{text}");
        assert_eq!(e.looked.len(), candidates().len());
    }

    #[test]
    fn committed_policies_resolve_from_any_folder() {
        let p = resolve(Path::new("policies/sift_keyframe_novelty/policy.json"));
        assert!(p.is_absolute() && p.is_file(), "{}", p.display());
        let missing = Path::new("policies/none-such");
        assert_eq!(resolve(missing), missing);
    }
}

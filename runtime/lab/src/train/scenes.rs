//! Scene lists: `procedural:0..24`, `procedural:5`, a glTF path, comma-separated.

use vantage_sim_bridge::sim::SceneSource;

pub fn parse_scenes(text: &str) -> Result<Vec<SceneSource>, String> {
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        if let Some(rest) = part.strip_prefix("procedural:") {
            if let Some((a, b)) = rest.split_once("..") {
                let a: u64 = a
                    .parse()
                    .map_err(|_| format!("{part:?}: bad range start"))?;
                let b: u64 = b.parse().map_err(|_| format!("{part:?}: bad range end"))?;
                if b <= a {
                    return Err(format!("{part:?}: empty range (the end is exclusive)"));
                }
                out.extend((a..b).map(SceneSource::Procedural));
            } else {
                let s: u64 = rest.parse().map_err(|_| format!("{part:?}: bad seed"))?;
                out.push(SceneSource::Procedural(s));
            }
        } else {
            let path = std::path::PathBuf::from(part);
            if !path.exists() {
                return Err(format!("{part:?}: no such scene file"));
            }
            out.push(SceneSource::File(path));
        }
    }
    if out.is_empty() {
        return Err("no scenes (e.g. procedural:0..24)".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_errors() {
        assert_eq!(
            parse_scenes("procedural:2..4, procedural:9").unwrap().len(),
            3
        );
        assert!(parse_scenes("procedural:4..4")
            .unwrap_err()
            .contains("exclusive"));
        assert!(parse_scenes("/no/such.glb")
            .unwrap_err()
            .contains("no such"));
    }
}

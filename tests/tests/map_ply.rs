//! `map.ply` as the 3DGS tools read it: written by `vantage_recon::ply::write`, read back by
//! the Python `plyfile` package (the reader of the 3DGS reference code and its viewers) in
//! the project's venv; every property, its order and every value checked, at SH degree 0
//! and 3.

use std::process::Command;
use vantage_testkit::gaussians::three_splats;
use vantage_testkit::python;

const READ: &str = r#"
import json, sys
from plyfile import PlyData
ply = PlyData.read(sys.argv[1])
v = ply["vertex"]
print(json.dumps({
    "format": ply.text and "ascii" or ply.byte_order,
    "names": [p.name for p in v.properties],
    "types": sorted({str(v.data.dtype[p.name]) for p in v.properties}),
    "rows": [[float(x) for x in row] for row in v.data.tolist()],
}))
"#;

#[test]
fn plyfile_reads_every_3dgs_property_of_our_maps() {
    let dir = tempfile::tempdir().unwrap();
    for degree in [0u32, 3] {
        let g = three_splats(degree);
        let path = dir.path().join(format!("map{degree}.ply"));
        std::fs::write(&path, vantage_recon::ply::write(&g)).unwrap();
        let out = vantage_testkit::run_ok(
            Command::new(python()).args(["-c", READ]).arg(&path),
            "plyfile (is it in the venv? scripts/install-deps installs it)",
        );
        let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let rest = g.sh_degree.rest();
        let mut names: Vec<String> = [
            "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        names.extend((0..3 * rest).map(|k| format!("f_rest_{k}")));
        names.extend(
            [
                "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
            ]
            .iter()
            .map(|s| s.to_string()),
        );
        assert_eq!(got["format"], "<", "binary little-endian");
        assert_eq!(got["names"], serde_json::json!(names), "degree {degree}");
        assert_eq!(got["types"], serde_json::json!(["float32"]));
        let rows = got["rows"].as_array().unwrap();
        assert_eq!(rows.len(), g.len());
        for (i, row) in rows.iter().enumerate() {
            let row: Vec<f32> = row
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            // position, a zero normal, the DC colour; f_rest channel-major, as 3DGS writes it
            // (all of red's bands, then green's, blue's); logit opacity, log scales, the
            // quaternion w first
            let [qx, qy, qz, qw] = g.rotations[i];
            let sh_rest = &g.sh_rest[i];
            let want: Vec<f32> = (g.means[i].to_array().into_iter())
                .chain([0.0; 3])
                .chain(g.sh_dc[i].to_array())
                .chain((0..3).flat_map(|c| (0..rest).map(move |k| sh_rest[k][c])))
                .chain([g.opacity_logits[i]])
                .chain(g.log_scales[i].to_array())
                .chain([qw, qx, qy, qz])
                .collect();
            assert_eq!(row, want, "degree {degree}, Gaussian {i}");
        }
        // and back through our own reader
        let back = vantage_recon::ply::read(&std::fs::read(&path).unwrap(), 8).unwrap();
        assert_eq!(back.means, g.means);
        assert_eq!(back.sh_degree, g.sh_degree);
    }
}

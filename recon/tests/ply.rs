//! The 3DGS `.ply` layout: every SH degree round-trips with the property names the 3DGS
//! tools use, `f_rest_*` is channel-major, and a header of no SH degree is refused.

use vantage_recon::ply::{read, write, PlyError};
use vantage_testkit::gaussians::three_splats;

#[test]
fn every_sh_degree_round_trips_with_the_3dgs_property_names() {
    for degree in 0..=3 {
        let g = three_splats(degree);
        let bytes = write(&g);
        let header = String::from_utf8_lossy(&bytes[..bytes.len().min(2000)]).to_string();
        let rest = 3 * g.sh_degree.rest();
        assert_eq!(header.matches("property float f_rest_").count(), rest);
        let back = read(&bytes, 4).unwrap();
        assert_eq!(back, g, "degree {degree}");
    }
}

#[test]
fn f_rest_is_channel_major_as_3dgs_writes_it() {
    let g = three_splats(1);
    let bytes = write(&g);
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let first: Vec<f32> = bytes[end..end + 18 * 4]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    // f_rest_0..2: red of coefficients 1..3, then green, then blue (Gaussian 0: k · (1,2,3))
    assert_eq!(
        &first[9..18],
        &[0.0, 1.0, 2.0, 0.0, 2.0, 4.0, 0.0, 3.0, 6.0]
    );
}

#[test]
fn an_f_rest_count_of_no_sh_degree_is_refused() {
    let bytes = write(&three_splats(1));
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap();
    let header = std::str::from_utf8(&bytes[..end]).unwrap();
    let mut edited = header.replace("f_rest_8", "f_other_8").into_bytes();
    edited.extend_from_slice(&bytes[end..]);
    let err = read(&edited, 4);
    assert!(matches!(err, Err(PlyError::ShRest(8))), "{err:?}");
}

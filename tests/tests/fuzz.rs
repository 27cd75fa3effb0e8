//! Every decoder of outside input under generated inputs (`vantage_testkit::fuzz`): wire
//! frames and messages, the glTF/GLB loader, the `.ply` reader, the checkpoint loader, the
//! layered TOML config, the odometry file, COLMAP's `images.txt` and the results JSONL.
//!
//! Properties: no panic, no hang, bounded allocation (the harness checks those), every error
//! says something, and what is accepted is what a consumer may rely on; round trips where a
//! writer exists. The generators are structure-aware: most cases start from a valid input
//! and break one thing, so they get past the first check. `VANTAGE_FUZZ_CASES` sets the
//! count (CI: the default 10⁴; `scripts/fuzz`: 10⁶).

use proptest::collection::vec;
use proptest::prelude::*;
use std::path::Path;
use vantage_sim_bridge::wire::{
    frame_layout, Action, ControlKind, ControlReply, ControlRequest, FrameHeader, FrameView,
    Intrinsics, OwnedFrame, Pose, PoseQuality, Primitive, StepResult, CONTROL_REASON_BYTES,
};
use vantage_testkit::fuzz::{self, Limits, PeakAlloc};

#[global_allocator]
static ALLOC: PeakAlloc = PeakAlloc;

/// Floats as a hostile peer sends them: ordinary values mostly, NaN, infinities, subnormals.
fn float() -> impl Strategy<Value = f32> {
    prop_oneof![8 => -100f32..100.0, 2 => proptest::num::f32::ANY]
}

/// A raw enum field: a known value mostly, anything sometimes.
fn raw_enum(known: u32) -> impl Strategy<Value = u32> {
    prop_oneof![8 => 0..known + 1, 1 => any::<u32>()]
}

fn pose() -> impl Strategy<Value = Pose> {
    let unit = (float(), float(), float(), float()).prop_map(|(x, y, z, w)| {
        let q = glam::Quat::from_xyzw(x, y, z, w);
        if q.is_finite() && q.length() > 1e-3 {
            q.normalize().to_array()
        } else {
            [0.0, 0.0, 0.0, 1.0]
        }
    });
    let raw = (float(), float(), float(), float()).prop_map(|(x, y, z, w)| [x, y, z, w]);
    (
        [float(), float(), float()],
        prop_oneof![4 => unit, 1 => raw],
    )
        .prop_map(|(t, r)| Pose {
            translation_m: t,
            rotation_xyzw: r,
        })
}

fn size() -> impl Strategy<Value = u32> {
    prop_oneof![8 => 0u32..48, 1 => any::<u32>()]
}

/// A frame header and payload: the geometry mostly consistent with the payload, then one
/// field or the payload's length perturbed.
fn frame() -> impl Strategy<Value = (FrameHeader, Vec<u8>)> {
    (
        prop_oneof![9 => Just(1u32), 1 => any::<u32>()],
        raw_enum(2),
        pose(),
        raw_enum(2),
        (float(), float(), float(), float()),
        (size(), size()),
        raw_enum(1),
        raw_enum(1),
        (any::<bool>(), -3i64..4),
        -4i64..4,
        any::<u64>(),
    )
        .prop_map(
            |(version, clock, pose, quality, (fx, fy, cx, cy), (w, h), pf, df, off, extra, seq)| {
                let with_depth = df == 1;
                let small = (w as u64) * (h as u64) <= 64 * 64;
                let (len, depth_offset) = if small {
                    frame_layout(w, h, with_depth)
                } else {
                    (64, 0)
                };
                let depth_offset = if off.0 {
                    (depth_offset as i64 + off.1).max(0) as u32
                } else {
                    (seq >> 40) as u32
                };
                let header = FrameHeader {
                    protocol_version: version,
                    clock_domain: clock,
                    sequence: seq,
                    world_from_camera: pose,
                    pose_quality: quality,
                    intrinsics: Intrinsics { fx, fy, cx, cy },
                    width: w,
                    height: h,
                    pixel_format: pf,
                    depth_format: df,
                    depth_offset,
                    ..FrameHeader::default()
                };
                let len = (len as i64 + extra).max(0) as usize;
                let payload = (0..len).map(|i| (i as u64 ^ seq) as u8).collect();
                (header, payload)
            },
        )
}

/// An 8-byte aligned copy of `payload`, as shared memory hands payloads out; the bytes are
/// `&cast_slice(&words)[..payload.len()]`.
fn aligned(payload: &[u8]) -> Vec<u64> {
    payload
        .chunks(8)
        .map(|c| {
            let mut b = [0u8; 8];
            b[..c.len()].copy_from_slice(c);
            u64::from_ne_bytes(b)
        })
        .collect()
}

#[test]
fn wire_frames() {
    fuzz::run(
        "wire: FrameView::new",
        Limits::SMALL_INPUT,
        frame(),
        |(header, payload)| {
            let words = aligned(&payload);
            let bytes = &bytemuck::cast_slice::<u64, u8>(&words)[..payload.len()];
            match FrameView::new(&header, bytes) {
                Ok(view) => {
                    let pixels = header.width as usize * header.height as usize;
                    prop_assert_eq!(view.rgb.len(), pixels * 3);
                    prop_assert_eq!(view.rgb, &payload[..pixels * 3]);
                    if let Some(d) = view.depth_mm {
                        prop_assert_eq!(d.len(), pixels);
                    }
                    if view.pose_quality() != PoseQuality::Invalid {
                        prop_assert!(header.world_from_camera.validate().is_ok());
                    }
                    let k = header.intrinsics;
                    use vantage_sim_bridge::wire::{
                        MAX_FOCAL_PX, MAX_PRINCIPAL_POINT_PX, MIN_FOCAL_PX,
                    };
                    let focal = MIN_FOCAL_PX..=MAX_FOCAL_PX;
                    prop_assert!(
                        focal.contains(&k.fx) && focal.contains(&k.fy),
                        "accepted intrinsics {:?}",
                        k
                    );
                    prop_assert!(
                        k.cx.abs() <= MAX_PRINCIPAL_POINT_PX
                            && k.cy.abs() <= MAX_PRINCIPAL_POINT_PX
                    );
                    // round trip through the owned copy
                    let owned = OwnedFrame::of(&view);
                    let again = owned.view();
                    prop_assert_eq!(again.rgb, view.rgb);
                    prop_assert_eq!(again.depth_mm, view.depth_mm);
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
            Ok(())
        },
    );
}

/// A frame a camera could send: valid geometry, plausible intrinsics, a pose, depth of any
/// value (0 is invalid, 65,535 mm the farthest), random colour.
fn plausible_frame() -> impl Strategy<Value = (FrameHeader, Vec<u8>)> {
    (
        (1u32..48, 1u32..48),
        (0.5f32..200.0, 0.5f32..200.0, -10f32..60.0, -10f32..60.0),
        pose(),
        1u32..3,
        any::<u64>(),
    )
        .prop_map(|((w, h), (fx, fy, cx, cy), pose, quality, seq)| {
            let (len, _) = frame_layout(w, h, true);
            let header = FrameHeader {
                sequence: seq,
                pose_quality: quality,
                ..FrameHeader::rgbd(w, h, Intrinsics { fx, fy, cx, cy }, pose)
            };
            let mut s = seq | 1;
            let payload = (0..len)
                .map(|_| {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    (s >> 56) as u8
                })
                .collect();
            (header, payload)
        })
}

/// Keyframes as a second publisher on the keyframe service may send them: the consumer's
/// check, then what it accepts inserted into a small 3DGS map and one step taken.
#[test]
fn wire_keyframes() {
    use vantage_runtime::keyframes::consumer::{check, KeyframeSink, MAX_KEYFRAME_DISTANCE_M};
    use vantage_runtime::keyframes::splat::SplatMapperSink;
    use vantage_sim_bridge::wire::KeyframeHeader;
    // the frame's camera moved out: near, a building away, a continent away, anything
    let scale = prop_oneof![4 => Just(1f32), 1 => Just(1e3f32), 1 => Just(1e6f32), 1 => float()];
    let mapped = std::sync::atomic::AtomicU32::new(0);
    let outcome = fuzz::run(
        "wire: keyframes (consumer check, then the 3DGS map)",
        Limits::SMALL_INPUT,
        (
            prop_oneof![3 => plausible_frame(), 1 => frame()],
            scale,
            any::<u64>(),
            float(),
        ),
        |((mut header, payload), scale, index, reward)| {
            for t in &mut header.world_from_camera.translation_m {
                *t *= scale;
            }
            let keyframe = KeyframeHeader {
                frame: header,
                keyframe_index: index,
                reward,
                ..KeyframeHeader::default()
            };
            let words = aligned(&payload);
            let bytes = &bytemuck::cast_slice::<u64, u8>(&words)[..payload.len()];
            let frame = match check(&keyframe, bytes) {
                Ok(frame) => frame,
                Err(e) => {
                    prop_assert!(!e.to_string().is_empty());
                    return Ok(());
                }
            };
            prop_assert!(frame.pose_quality() != PoseQuality::Invalid);
            let t = glam::Vec3::from_array(header.world_from_camera.translation_m);
            prop_assert!(t.as_dvec3().length() <= MAX_KEYFRAME_DISTANCE_M as f64);
            let mut sink = SplatMapperSink::new(
                vantage_recon::mapper::MapperConfig {
                    capacity: 2048,
                    iterations_per_keyframe: 1,
                    ..Default::default()
                },
                1,
            );
            sink.insert(&keyframe, &frame);
            mapped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            // whatever it seeded and stepped stays finite (a step's NaN is removed, counted)
            let g = sink.mapper.gaussians_mut();
            for i in 0..g.len() {
                prop_assert!(
                    g.is_finite(i),
                    "Gaussian {} of {} is not finite",
                    i,
                    g.len()
                );
            }
            Ok(())
        },
    );
    // the generator gets past the check often enough to test the map
    let mapped = mapped.into_inner();
    eprintln!("{mapped} of {} keyframes reached the map", outcome.cases);
    assert!(
        mapped * 20 >= outcome.cases,
        "{mapped} of {} keyframes reached the map",
        outcome.cases
    );
}

#[test]
fn wire_messages() {
    let message = (
        prop_oneof![9 => Just(1u32), 1 => any::<u32>()],
        raw_enum(4),
        any::<u64>(),
        pose(),
        ".{0,200}",
    );
    fuzz::run(
        "wire: Action, StepResult, ControlRequest, ControlReply",
        Limits::SMALL_INPUT,
        message,
        |(version, kind, id, pose, reason)| {
            // actions: a decoded primitive is one this build knows, and constructors round-trip
            let mut action = Action::new(id, Primitive::Stop, id, id);
            action.protocol_version = version;
            action.primitive = kind;
            match action.decode() {
                Ok(p) => prop_assert!(version == 1 && p as u32 == kind),
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
            for p in [Primitive::Stop].into_iter().chain(Primitive::MOTIONS) {
                prop_assert_eq!(Action::new(id, p, id, id).decode().ok(), Some(p));
            }
            // step results
            let mut step = StepResult::new(id, id, id);
            step.protocol_version = version;
            step.motion_state = kind;
            match step.decode() {
                Ok(s) => prop_assert!(version == 1 && s as u32 == kind),
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
            // control requests: rendering needs a valid pose
            let mut request = ControlRequest::render_at(id, pose);
            request.protocol_version = version;
            request.kind = kind;
            match request.decode() {
                Ok(ControlKind::RenderAtPose) => prop_assert!(pose.validate().is_ok()),
                Ok(k) => prop_assert!(version == 1 && k as u32 == kind),
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
            // control replies: a refusal's reason is the longest prefix that fits
            let reply = ControlReply::refused(id, id, &reason);
            let back = reply.reason();
            prop_assert!(back.len() <= CONTROL_REASON_BYTES);
            prop_assert!(reason.starts_with(&back));
            if reason.len() <= CONTROL_REASON_BYTES && !reason.contains('\0') {
                prop_assert_eq!(back, reason);
            }
            Ok(())
        },
    );
}

/// One way of breaking a valid file.
#[derive(Debug, Clone)]
enum Mutation {
    None,
    Truncate(f64),
    Flip(Vec<(f64, u8)>),
    /// Replace a decimal number in the text part with this one.
    Number(f64, u64),
    Insert(f64, Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let at = 0.0..1.0f64;
    prop_oneof![
        1 => Just(Mutation::None),
        2 => at.clone().prop_map(Mutation::Truncate),
        3 => vec((at.clone(), any::<u8>()), 1..6).prop_map(Mutation::Flip),
        3 => (at.clone(), prop_oneof![Just(0u64), 0..1000u64, Just(1u64 << 31), Just(u32::MAX as u64), any::<u64>()])
            .prop_map(|(a, n)| Mutation::Number(a, n)),
        1 => (at, vec(any::<u8>(), 1..32)).prop_map(|(a, b)| Mutation::Insert(a, b)),
    ]
}

/// `bytes` broken as `m` says; `text_end` bounds where numbers are looked for.
fn mutate(bytes: &[u8], text_end: usize, m: &Mutation) -> Vec<u8> {
    let mut out = bytes.to_vec();
    let at = |f: f64, n: usize| ((f * n as f64) as usize).min(n.saturating_sub(1));
    match m {
        Mutation::None => {}
        Mutation::Truncate(f) => out.truncate(at(*f, bytes.len())),
        Mutation::Flip(_) if out.is_empty() => {}
        Mutation::Flip(flips) => {
            for (f, b) in flips {
                let i = at(*f, out.len());
                out[i] ^= b | 1;
            }
        }
        Mutation::Number(f, n) => {
            let text = &bytes[..text_end.min(bytes.len())];
            let starts: Vec<usize> = (0..text.len())
                .filter(|&i| text[i].is_ascii_digit() && (i == 0 || !text[i - 1].is_ascii_digit()))
                .collect();
            if let Some(&s) = starts.get(at(*f, starts.len())) {
                let e = (s..text.len())
                    .find(|&i| !text[i].is_ascii_digit())
                    .unwrap_or(text.len());
                out.splice(s..e, n.to_string().into_bytes());
            }
        }
        Mutation::Insert(f, b) => {
            let i = at(*f, out.len() + 1);
            out.splice(i..i, b.iter().copied());
        }
    }
    out
}

#[test]
fn ply_reader() {
    use vantage_recon::ply;
    use vantage_testkit::gaussians::{random_gaussians, SceneSpec};
    let strategy = (0u64..1 << 20, 0usize..12, 0u32..4, mutation(), 0usize..24);
    fuzz::run(
        "ply: recon::ply::read",
        Limits::SMALL_INPUT,
        strategy,
        |(seed, n, degree, m, capacity)| {
            let spec = SceneSpec {
                half_extent: glam::Vec3::splat(1.0),
                scale: 0.05..0.2,
                aspect: None,
                rotation: 1.0,
                opacity: 0.3..0.7,
                colour: Some(0.1..0.9),
                sh_rest: 0.2,
                sh_grey: false,
            };
            let g = random_gaussians(seed, n, degree, &spec);
            let bytes = ply::write(&g);
            let header = bytes
                .windows(10)
                .position(|w| w == b"end_header")
                .unwrap_or(0);
            let input = mutate(&bytes, header, &m);
            match ply::read(&input, capacity) {
                Ok(back) => {
                    prop_assert!(back.len() <= capacity);
                    if matches!(m, Mutation::None) {
                        prop_assert_eq!(&back.means, &g.means);
                        prop_assert_eq!(&back.opacity_logits, &g.opacity_logits);
                        prop_assert_eq!(&back.sh_dc, &g.sh_dc);
                    }
                }
                Err(e) => {
                    prop_assert!(!e.to_string().is_empty());
                    if matches!(m, Mutation::None) {
                        prop_assert!(
                            n > capacity,
                            "a valid file with {} ≤ {} was refused: {}",
                            n,
                            capacity,
                            e
                        );
                    }
                }
            }
            Ok(())
        },
    );
}

/// Lines of an odometry or `images.txt` file: valid mostly, some token broken.
fn numeric_lines(fields: usize) -> impl Strategy<Value = Vec<Vec<String>>> {
    let token = prop_oneof![
        6 => (-1e3f64..1e3).prop_map(|v| format!("{v}")),
        1 => Just("0".to_string()),
        1 => prop_oneof![Just("nan"), Just("inf"), Just("-inf"), Just("1e40"), Just("x"), Just("")].prop_map(String::from),
        1 => any::<u64>().prop_map(|v| v.to_string()),
        1 => "[0-9.,#e-]{1,24}",
    ];
    vec(vec(token, fields - 1..fields + 2), 0..12)
}

#[test]
fn odometry_file() {
    use vantage_runtime::adapters::pose_track::PoseTrack;
    let strategy = (
        numeric_lines(8),
        prop_oneof![Just(" "), Just(","), Just("\t")],
        any::<bool>(),
    );
    fuzz::run(
        "odometry: PoseTrack::parse",
        Limits::SMALL_INPUT,
        strategy,
        |(lines, sep, comment)| {
            let mut text = String::new();
            if comment {
                text.push_str("# t x y z qx qy qz qw\n");
            }
            for l in &lines {
                text.push_str(&l.join(sep));
                text.push('\n');
            }
            match PoseTrack::parse(&text, "poses.txt", 50_000_000) {
                Ok(track) => {
                    for t in [0u64, 1, 1 << 40, u64::MAX] {
                        if let Some(p) = track.at(t) {
                            prop_assert!(
                                p.validate().is_ok(),
                                "interpolated pose {:?} at {}",
                                p,
                                t
                            );
                        }
                    }
                }
                Err(e) => prop_assert!(e.to_string().contains("poses.txt line")),
            }
            Ok(())
        },
    );
}

#[test]
fn colmap_images_txt() {
    use vantage_lab::episode::colmap::parse_images_txt;
    let strategy = (numeric_lines(9), vec(any::<bool>(), 12));
    fuzz::run(
        "colmap: images.txt",
        Limits::SMALL_INPUT,
        strategy,
        |(lines, points)| {
            let mut text = String::from("# Image list with two lines of data per image:\n");
            for (i, l) in lines.iter().enumerate() {
                text.push_str(&l.join(" "));
                text.push_str(&format!(" {i:05}.png\n"));
                if points.get(i).copied().unwrap_or(true) {
                    text.push_str("1.0 2.0 -1\n");
                }
            }
            match parse_images_txt(&text) {
                Ok(images) => {
                    for im in &images {
                        prop_assert!(
                            im.model_from_camera.validate().is_ok(),
                            "image {} accepted with pose {:?}",
                            im.index,
                            im.model_from_camera
                        );
                    }
                    prop_assert!(images.windows(2).all(|w| w[0].index <= w[1].index));
                }
                Err(e) => prop_assert!(e.to_string().contains("images.txt")),
            }
            Ok(())
        },
    );
}

/// The dotted keys of `T`'s defaults and their values (the loader's own walk).
fn default_leaves<T: serde::Serialize + Default>() -> Vec<(String, toml::Value)> {
    let mut out = std::collections::BTreeMap::new();
    let table = toml::Table::try_from(T::default()).unwrap();
    vantage_runtime::layered::leaves("", &table, &mut out);
    out.into_iter().collect()
}

#[test]
fn layered_config() {
    use vantage_runtime::config::RunConfig;
    let leaves = default_leaves::<RunConfig>();
    let n = leaves.len();
    let value = prop_oneof![
        3 => Just(None),
        1 => any::<i64>().prop_map(|v| Some(toml::Value::Integer(v))),
        1 => float().prop_map(|v| Some(toml::Value::Float(v as f64))),
        1 => "[a-z_+*.0-9]{0,12}".prop_map(|v| Some(toml::Value::String(v))),
        1 => any::<bool>().prop_map(|v| Some(toml::Value::Boolean(v))),
    ];
    let edits = vec((0..n, value, 0u8..8), 0..8);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("vantage.toml");
    fuzz::run(
        "config: layered TOML (RunConfig)",
        Limits::SMALL_INPUT,
        (edits, mutation()),
        |(edits, m)| {
            let mut doc = toml::Table::new();
            for (i, v, typo) in &edits {
                let (key, default) = &leaves[*i];
                let key = if *typo == 0 {
                    format!("{key}x")
                } else {
                    key.clone()
                };
                let value = v.clone().unwrap_or_else(|| default.clone());
                let mut node = &mut doc;
                let parts: Vec<&str> = key.split('.').collect();
                for p in &parts[..parts.len() - 1] {
                    node = node
                        .entry(p.to_string())
                        .or_insert_with(|| toml::Value::Table(Default::default()))
                        .as_table_mut()
                        .expect("a section");
                }
                node.insert(parts[parts.len() - 1].to_string(), value);
            }
            let text = toml::to_string(&doc).unwrap();
            let text = mutate(text.as_bytes(), text.len(), &m);
            std::fs::write(&path, &text).unwrap();
            match RunConfig::load(None, Some(&path), &[]) {
                Ok(l) => {
                    // round trip: the merged configuration printed and read back is the same
                    let printed = toml::to_string(&l.config).unwrap();
                    std::fs::write(&path, &printed).unwrap();
                    match RunConfig::load(None, Some(&path), &[]) {
                        Ok(again) => {
                            prop_assert_eq!(toml::to_string(&again.config).unwrap(), printed)
                        }
                        Err(e) => prop_assert!(false, "the printed config does not load: {}", e),
                    }
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
            Ok(())
        },
    );
}

fn write_checkpoint(dir: &Path, seed: u64) -> std::path::PathBuf {
    use vantage_policy::arch::Arch;
    let mut arch = Arch::default();
    arch.obs.width = 8;
    arch.obs.height = 8;
    let values: Vec<Vec<f32>> = arch
        .params()
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let n: usize = p.shape.iter().product();
            (0..n)
                .map(|i| ((i + k) as u64 ^ seed) as f32 * 1e-3)
                .collect()
        })
        .collect();
    let path = dir.join("policy");
    vantage_policy::checkpoint::save(&path, &arch, &values, serde_json::json!({"seed": seed}))
        .unwrap();
    path
}

#[test]
fn checkpoint_loader() {
    use vantage_policy::checkpoint::{fnv1a64, load, paths};
    let dir = tempfile::tempdir().unwrap();
    let base = write_checkpoint(dir.path(), 7);
    let (weights, json) = paths(&base);
    let (good_weights, good_json) = (
        std::fs::read(&weights).unwrap(),
        std::fs::read(&json).unwrap(),
    );
    let (_, good_values) = load(&base).unwrap();
    fuzz::run(
        "checkpoint: policy.json + safetensors",
        Limits::SMALL_INPUT,
        (any::<bool>(), mutation(), any::<bool>()),
        |(in_weights, m, fix_checksum)| {
            let (mut w, mut j) = (good_weights.clone(), good_json.clone());
            if in_weights {
                // the safetensors header is JSON too: numbers there are offsets and shapes
                let header = 8 + u64::from_le_bytes(w[..8].try_into().unwrap()) as usize;
                w = mutate(&w, header, &m);
                if fix_checksum {
                    // reach the tensor checks past the checksum
                    let text = String::from_utf8(j.clone()).unwrap();
                    let old = format!("{:016x}", fnv1a64(&good_weights));
                    j = text
                        .replace(&old, &format!("{:016x}", fnv1a64(&w)))
                        .into_bytes();
                }
            } else {
                j = mutate(&j, j.len(), &m);
            }
            std::fs::write(&weights, &w).unwrap();
            std::fs::write(&json, &j).unwrap();
            match load(&base) {
                Ok((_, values)) => {
                    prop_assert_eq!(values.len(), good_values.len());
                    for (a, b) in values.iter().zip(&good_values) {
                        prop_assert_eq!(a.len(), b.len());
                    }
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
            Ok(())
        },
    );
}

#[test]
fn results_jsonl() {
    use vantage_lab::eval::experiment::read_rows;
    let committed = std::fs::read_to_string(vantage_testkit::root().join("docs/results/v2.jsonl"))
        .expect("the committed v2 results");
    let rows: Vec<String> = committed.lines().take(4).map(String::from).collect();
    assert!(!rows.is_empty());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.jsonl");
    fuzz::run(
        "results: JSONL rows",
        Limits::SMALL_INPUT,
        (vec(0..rows.len(), 0..4), mutation(), any::<bool>()),
        |(pick, m, last_only)| {
            let mut text = String::new();
            for &i in &pick {
                text.push_str(&rows[i]);
                text.push('\n');
            }
            let bytes = if last_only && !pick.is_empty() {
                // a torn append: only the last line is broken
                let cut = text.len() - rows[pick[pick.len() - 1]].len() - 1;
                let mut b = text.as_bytes()[..cut].to_vec();
                b.extend(mutate(&text.as_bytes()[cut..], text.len() - cut, &m));
                b
            } else {
                mutate(text.as_bytes(), text.len(), &m)
            };
            std::fs::write(&path, &bytes).unwrap();
            match read_rows(&path) {
                Ok(got) => {
                    prop_assert!(got.len() <= pick.len() + 1);
                    if matches!(m, Mutation::None) {
                        prop_assert_eq!(got.len(), pick.len());
                    }
                    // what was kept reads back the same, and the file now parses whole
                    let again = read_rows(&path);
                    prop_assert!(again.is_ok());
                    prop_assert_eq!(again.unwrap().len(), got.len());
                }
                Err(e) => prop_assert!(e.to_string().contains("results.jsonl"), "{}", e),
            }
            Ok(())
        },
    );
}

/// A GLB: `nodes` (children by index, so cycles, shared children and dangling indices are
/// possible), one mesh whose accessors claim `count` elements, and a binary chunk.
fn glb(
    nodes: &[Vec<usize>],
    meshes: &[bool],
    count: u64,
    bin: usize,
    stride: Option<u8>,
    indexed: bool,
) -> Vec<u8> {
    use serde_json::json;
    let node_json: Vec<_> = nodes
        .iter()
        .zip(meshes.iter().cycle())
        .map(|(children, &mesh)| {
            let mut n = json!({});
            if !children.is_empty() {
                n["children"] = json!(children);
            }
            if mesh {
                n["mesh"] = json!(0);
            }
            n
        })
        .collect();
    let mut view = json!({"buffer": 0, "byteOffset": 0, "byteLength": bin});
    if let Some(s) = stride {
        view["byteStride"] = json!(s as u32 * 4);
    }
    let mut primitive = json!({"attributes": {"POSITION": 0}});
    if indexed {
        primitive["indices"] = json!(1);
    }
    let doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": node_json,
        "meshes": [{"primitives": [primitive]}],
        "buffers": [{"byteLength": bin}],
        "bufferViews": [view],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3",
             "min": [-1, -1, -1], "max": [1, 1, 1]},
            {"bufferView": 0, "componentType": 5125, "count": count, "type": "SCALAR"}
        ]
    });
    let data: Vec<u8> = (0..bin)
        .map(|i| if i % 4 == 3 { 0x3f } else { 0 })
        .collect();
    vantage_testkit::glb(&serde_json::to_vec(&doc).unwrap(), &data)
}

#[test]
fn gltf_loader() {
    use vantage_sim_bridge::sim::gltf_load::load_slice;
    let nodes = (1usize..40).prop_flat_map(|n| vec(vec(0..n + 1, 0..4), n..n + 1));
    let count = prop_oneof![4 => 0u64..64, 1 => Just(1u64 << 31), 1 => Just(u32::MAX as u64), 1 => any::<u64>()];
    let strategy = (
        nodes,
        vec(any::<bool>(), 1..4),
        count,
        prop_oneof![Just(0usize), 1usize..1024],
        proptest::option::of(1u8..8),
        any::<bool>(),
        mutation(),
    );
    fuzz::run(
        "gltf: GLB loader",
        Limits::SMALL_INPUT,
        strategy,
        |(nodes, meshes, count, bin, stride, indexed, m)| {
            let bytes = glb(&nodes, &meshes, count, bin, stride, indexed);
            let json_end = 20 + u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
            let input = mutate(&bytes, json_end, &m);
            match load_slice(&input, "fuzz.glb", None) {
                Ok(scene) => {
                    prop_assert!(!scene.indices.is_empty());
                    prop_assert!(scene
                        .indices
                        .iter()
                        .all(|&i| (i as usize) < scene.positions.len()));
                    prop_assert!(scene.positions.iter().all(|p| p.is_finite()));
                }
                Err(e) => prop_assert!(e.to_string().contains("fuzz")),
            }
            Ok(())
        },
    );
}

/// The gltf case the 10⁵ run found, which CI's 10⁴ cases do not reach: one vertex 2,000 km
/// above a 4 × 4 m floor made the floor estimate's dense histogram 42 million bands (335 MB).
#[test]
fn gltf_loader_a_far_vertex_costs_no_memory() {
    use serde_json::json;
    use vantage_sim_bridge::sim::gltf_load::load_slice;
    let floor = [
        [-2.0, 0.0, -2.0],
        [-2.0, 0.0, 2.0],
        [2.0, 0.0, 2.0],
        [-2.0, 0.0, -2.0],
        [2.0, 0.0, 2.0],
        [2.0, 0.0, -2.0],
    ];
    // a sliver of 1 m² facing z, reaching 2,000 km up (too small to make the scene z-up)
    let far = [[0.0, 0.0, 0.0], [1e-6, 0.0, 0.0], [0.0, 2.0e6, 0.0]];
    let points: Vec<[f32; 3]> = floor.iter().chain(&far).copied().collect();
    let bin: Vec<u8> = points
        .iter()
        .flatten()
        .flat_map(|v: &f32| v.to_le_bytes())
        .collect();
    let doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": bin.len()}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": points.len(),
                       "type": "VEC3", "min": [-2, 0, -2], "max": [2, 2.0e6, 2]}]
    });
    let bytes = vantage_testkit::glb(&serde_json::to_vec(&doc).unwrap(), &bin);
    let (scene, peak) = fuzz::peak_during(|| load_slice(&bytes, "far.glb", None));
    let scene = scene.expect("a valid GLB with one far vertex loads");
    assert!(
        scene.floor_y.abs() < 0.05,
        "the floor is the 4 × 4 m quad at y = 0, got {}",
        scene.floor_y
    );
    assert!(
        peak < Limits::SMALL_INPUT.alloc_bytes,
        "loading held {peak} bytes at its peak, over the fuzz cap of {}",
        Limits::SMALL_INPUT.alloc_bytes
    );
}

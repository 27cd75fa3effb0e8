//! The wire protocol's layout is frozen in `wire-layout.json` (size, alignment, type name and
//! every field's offset of each type): the Rust types must keep it, and so must the Python
//! ctypes mirror, field by field.

use core::mem::{align_of, offset_of, size_of};
use iceoryx2::prelude::ZeroCopySend;
use serde_json::{json, Value};
use std::process::Command;
use vantage_sim_bridge::wire::*;

macro_rules! layout_of {
    ($ty:ty, [$($field:ident),+ $(,)?]) => {{
        let mut fields = serde_json::Map::new();
        $(fields.insert(stringify!($field).to_string(), json!(offset_of!($ty, $field)));)+
        json!({
            "type_name": unsafe { <$ty as ZeroCopySend>::type_name() },
            "size": size_of::<$ty>(),
            "align": align_of::<$ty>(),
            "fields": fields,
        })
    }};
}

fn rust_layout() -> Value {
    json!({
        "Pose": layout_of!(Pose, [translation_m, rotation_xyzw]),
        "Intrinsics": layout_of!(Intrinsics, [fx, fy, cx, cy]),
        "FrameHeader": layout_of!(FrameHeader, [
            protocol_version, clock_domain, sequence, capture_timestamp_ns, answers_action,
            episode_id, world_from_camera, pose_quality, intrinsics, width, height,
            pixel_format, depth_format, depth_offset,
        ]),
        "Action": layout_of!(Action, [
            protocol_version, primitive, sequence, timestamp_ns, decided_on_frame, time_to_live_ns,
        ]),
        "StepResult": layout_of!(StepResult, [
            protocol_version, motion_state, action_sequence, frame_sequence, episode_id,
            timestamp_ns, collided, reset, _reserved,
        ]),
        "ControlRequest": layout_of!(ControlRequest, [
            protocol_version, kind, request_id, seed, world_from_camera, _reserved,
        ]),
        "ControlReply": layout_of!(ControlReply, [
            protocol_version, status, request_id, episode_id, frame_sequence, reason,
        ]),
        "KeyframeHeader": layout_of!(KeyframeHeader, [
            frame, keyframe_index, reward, keypoints, inliers, _reserved,
        ]),
        "Telemetry": layout_of!(Telemetry, [
            protocol_version, clock_domain, tick, timestamp_ns, frame_sequence,
            action_sequence, rewarded_action, primitive, flags, reward, keypoints, inliers,
            _reserved, stage_ns, deadline_misses, keyframes, rejected_frames, stale_ticks,
        ]),
    })
}

/// Protocol version 1's layout; a change to it is a new protocol version.
fn frozen_layout() -> Value {
    serde_json::from_str(include_str!("wire-layout.json")).expect("wire-layout.json")
}

#[test]
fn rust_types_keep_the_frozen_layout() {
    let (rust, frozen) = (rust_layout(), frozen_layout());
    for (name, expected) in frozen.as_object().unwrap() {
        assert_eq!(&rust[name], expected, "the layout of {name} moved");
    }
    assert_eq!(rust, frozen);
}

#[test]
fn python_mirror_matches_rust_layout() {
    let python_dir = concat!(env!("CARGO_MANIFEST_DIR"), "/python");
    let out = vantage_testkit::run_ok(
        Command::new("python3")
            .args(["-m", "vantage_bridge.wire", "--layout"])
            .current_dir(python_dir),
        "the python mirror (python3 comes from scripts/install-deps)",
    );
    let python: Value = serde_json::from_slice(&out.stdout).expect("layout JSON");
    let rust = rust_layout();
    for (name, expected) in rust.as_object().unwrap() {
        assert_eq!(
            &python[name], expected,
            "layout of {name} differs between Rust and Python"
        );
    }
    assert_eq!(
        python.as_object().unwrap().len(),
        rust.as_object().unwrap().len()
    );
}

#[test]
fn python_frame_layout_matches_rust() {
    let python_dir = concat!(env!("CARGO_MANIFEST_DIR"), "/python");
    for (w, h) in [(5u32, 3u32), (256, 256), (640, 480)] {
        let out = Command::new("python3")
            .args(["-c", &format!("from vantage_bridge.wire import frame_layout; print(*frame_layout({w},{h},True))")])
            .current_dir(python_dir)
            .output()
            .unwrap();
        let text = String::from_utf8(out.stdout).unwrap();
        let (len, off) = frame_layout(w, h, true);
        assert_eq!(text.trim(), format!("{len} {off}"));
    }
}

#[test]
fn python_service_names_match_rust() {
    let python_dir = concat!(env!("CARGO_MANIFEST_DIR"), "/python");
    // services.py imports no iceoryx2 at module level, so the system python3 reads it
    let out = vantage_testkit::run_ok(
        Command::new("python3")
            .args([
                "-c",
                "import json; from vantage_bridge.services import ServiceNames; print(json.dumps(vars(ServiceNames('p/q'))))",
            ])
            .current_dir(python_dir),
        "the python service names",
    );
    let python: Value = serde_json::from_slice(&out.stdout).expect("names JSON");
    let rust = ServiceNames::with_prefix("p/q");
    let expected = [
        ("frames", &rust.frames),
        ("frame_event", &rust.frame_event),
        ("actions", &rust.actions),
        ("step_results", &rust.step_results),
        ("control", &rust.control),
        ("control_replies", &rust.control_replies),
        ("views", &rust.views),
    ];
    for (field, name) in expected {
        assert_eq!(python[field], json!(name), "{field}");
    }
    assert_eq!(
        python.as_object().unwrap().len(),
        expected.len(),
        "{python}"
    );
}

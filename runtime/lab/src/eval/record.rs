//! An evaluation in Rerun (`vantage eval --rerun FILE`), written when the run is scored: the
//! capture's path and the frames that were mapped on the `step` timeline with the map's
//! scene-view PSNR while it was captured, the fitted 3DGS map, and every scene view as
//! map | truth | observed mask with its scores on the `scene_view` timeline.

use super::Evaluated;
use vantage_record::Recording;

const STEP: &str = "step";
const SCENE_VIEW: &str = "scene_view";

pub fn log(recording: &Recording, e: &Evaluated) {
    let c = &e.capture;
    for (i, frame) in c.mapped_with_index() {
        let h = &frame.header;
        let entity = if c.keyframe_frames.contains(&i) {
            format!("world/keyframes/{i:04}")
        } else {
            format!("world/mapped/{i:04}")
        };
        recording.camera(
            STEP,
            i as i64,
            &entity,
            &h.world_from_camera,
            &h.intrinsics,
            frame.view().rgb,
            (h.width, h.height),
        );
    }
    for t in &c.trace {
        recording.scalar(
            STEP,
            t.step as i64,
            "eval/scene_psnr_db",
            t.scene_psnr_db as f64,
        );
        recording.scalar(STEP, t.step as i64, "eval/keyframes", t.keyframes as f64);
    }
    recording.trajectory(c.trajectory.len() as u64, &c.trajectory);
    // the map holds what the result counts; the reader sizes its arrays to this
    match vantage_recon::ply::read(&e.map_ply, e.result.ground_truth.gaussians.max(1)) {
        Ok(g) => recording.splats(STEP, c.trajectory.len() as i64, &g),
        Err(err) => tracing::warn!("the map did not read back for the recording: {err}"),
    }
    let (w, h) = e.scene_views.map_size();
    let scores = &e.result.ground_truth.scene.per_view;
    for (i, ((render, truth), mask)) in e
        .renders_gt
        .scene
        .iter()
        .zip(&e.scene_views.truth)
        .zip(&e.renders_gt.observed)
        .enumerate()
    {
        let (img, iw, ih) = super::report::triptych(render, truth, mask, w, h);
        recording.image(SCENE_VIEW, i as i64, "eval/scene_view", &img, iw, ih);
        if let Some(s) = scores.get(i) {
            recording.scalar(SCENE_VIEW, i as i64, "eval/view_psnr_db", s.psnr_db as f64);
            recording.scalar(
                SCENE_VIEW,
                i as i64,
                "eval/view_observed",
                s.observed_fraction as f64,
            );
            if let Some(p) = s.observed_psnr_db {
                recording.scalar(SCENE_VIEW, i as i64, "eval/view_observed_psnr_db", p as f64);
            }
        }
    }
    recording.flush();
}

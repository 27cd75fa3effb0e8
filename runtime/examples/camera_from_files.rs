//! A camera source that is not the simulator: recorded images (PNG/JPEG, sorted by name)
//! published as wire frames on `<prefix>/camera/frames` at a fixed rate, each with the pose
//! an odometry file gives at its timestamp (`t x y z qx qy qz qw`, integer nanoseconds or
//! TUM-style seconds; world y-up, OpenCV camera axes), or `pose_quality = Invalid` where the
//! odometry has a gap. A live driver (V4L2, a vendor SDK) does the same per captured frame.
//!
//! cargo run --release -p vantage-runtime --example camera_from_files -- \
//!     --images rgb/ --poses groundtruth.txt --prefix vantage --rate-hz 10
//! then, beside it: vantage run --prefix vantage

use anyhow::{bail, Context, Result};
use clap::Parser;
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use vantage_runtime::adapters::pose_track::{parse_timestamp_ns, PoseTrack};
use vantage_sim_bridge::wire::*;

#[derive(Parser)]
struct Args {
    /// Folder of images; a numeric file stem is the capture time (ns, or seconds with a dot).
    #[arg(long)]
    images: PathBuf,
    /// Odometry poses by timestamp.
    #[arg(long)]
    poses: Option<PathBuf>,
    #[arg(long, default_value = "vantage")]
    prefix: String,
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    #[arg(long, default_value_t = 90.0)]
    hfov_deg: f32,
    /// A frame further than this from any pose has no pose.
    #[arg(long, default_value_t = 50.0)]
    max_gap_ms: f64,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&args.images)
        .with_context(|| format!("reading {}", args.images.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension()
                .is_some_and(|e| matches!(e.to_str(), Some("png" | "jpg" | "jpeg")))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("no .png/.jpg images in {}", args.images.display());
    }
    let track = match &args.poses {
        Some(p) => PoseTrack::load(p, (args.max_gap_ms * 1e6) as u64)?,
        None => PoseTrack::new(0),
    };
    let first = image::open(&files[0])?.to_rgb8();
    let (w, h) = first.dimensions();
    let intrinsics = Intrinsics::from_hfov(w, h, args.hfov_deg.to_radians());
    let names = ServiceNames::with_prefix(&args.prefix);
    let node = vantage_sim_bridge::node::node::<ipc::Service>()?;
    let (len, _) = frame_layout(w, h, false);
    let publisher = open_frame_service(&node, &names.frames)?
        .publisher_builder()
        .initial_max_slice_len(len)
        .allocation_strategy(AllocationStrategy::Static)
        .create()?;
    // raised after each frame: the loop starts its tick when the frame lands
    let frame_event = open_frame_event(&node, &names.frame_event)?
        .notifier_builder()
        .create()?;
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let start = Instant::now();
    let (mut without_pose, mut sequence) = (0, 0u64);
    for (i, file) in files.iter().enumerate() {
        let img = image::open(file)
            .with_context(|| format!("decoding {}", file.display()))?
            .to_rgb8();
        if img.dimensions() != (w, h) {
            bail!(
                "{} is {:?}, the first image {w}×{h}: one size per stream",
                file.display(),
                img.dimensions()
            );
        }
        let stamp = file
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(parse_timestamp_ns)
            .unwrap_or(i as u64 * period.as_nanos() as u64);
        let pose = track.at(stamp);
        without_pose += pose.is_none() as u32;
        // absolute deadlines: next += period
        let due = start + period * i as u32;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let mut sample = publisher.loan_slice_uninit(len)?;
        sequence += 1;
        *sample.user_header_mut() = FrameHeader {
            protocol_version: PROTOCOL_VERSION,
            clock_domain: ClockDomain::Monotonic as u32,
            sequence,
            capture_timestamp_ns: monotonic_ns(),
            answers_action: 0,
            episode_id: 1,
            world_from_camera: pose.unwrap_or(Pose::IDENTITY),
            pose_quality: if pose.is_some() {
                PoseQuality::GroundTruth as u32
            } else {
                PoseQuality::Invalid as u32
            },
            intrinsics,
            width: w,
            height: h,
            pixel_format: PixelFormat::Rgb8 as u32,
            depth_format: DepthFormat::None as u32,
            depth_offset: 0,
        };
        let sample = sample.write_from_slice(img.as_raw());
        sample.send()?;
        frame_event.notify()?;
    }
    println!(
        "published {sequence} frames from {} ({without_pose} without a pose)",
        args.images.display()
    );
    Ok(())
}

//! `vantage doctor`: a preflight on the robot's computer. Each check says what it found
//! and, when something is wrong, how to fix it; a failed check makes the exit status
//! non-zero (a warning does not).

use crate::config::{PolicyKind, RunConfig};
use std::path::Path;
use vantage_sim_bridge::wire::{frame_layout, FRAME_BUFFER, KEYFRAME_BUFFER_MAX};

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    Warn,
    Fail,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Check {
    pub name: &'static str,
    pub status: Status,
    pub found: String,
    /// What to do (empty when all is well).
    pub fix: String,
}

fn check(
    name: &'static str,
    status: Status,
    found: impl Into<String>,
    fix: impl Into<String>,
) -> Check {
    Check {
        name,
        status,
        found: found.into(),
        fix: fix.into(),
    }
}

fn vulkan_loader() -> Check {
    let name = c"libvulkan.so.1";
    // SAFETY: dlopen with a valid C string; the handle is closed again at once
    let handle = unsafe { libc::dlopen(name.as_ptr(), libc::RTLD_NOW | libc::RTLD_LOCAL) };
    if handle.is_null() {
        check("vulkan loader", Status::Fail, "libvulkan.so.1 not found",
              "apt-get install libvulkan1 mesa-vulkan-drivers (lavapipe, the CPU fallback), or the GPU vendor's Vulkan driver")
    } else {
        unsafe { libc::dlclose(handle) };
        check("vulkan loader", Status::Ok, "libvulkan.so.1 loads", "")
    }
}

fn adapter() -> Check {
    match vantage_sim_bridge::sim::render::Gpu::new() {
        Ok(g) => {
            let i = &g.adapter_info;
            let found = format!("{} ({:?}, {:?})", i.name, i.device_type, i.backend);
            if format!("{:?}", i.device_type) == "Cpu" {
                check("gpu adapter", Status::Warn, found,
                      "a CPU fallback: everything runs, the mapper and renderer slowly; install the GPU's Vulkan driver for speed")
            } else {
                check("gpu adapter", Status::Ok, found, "")
            }
        }
        Err(e) => check("gpu adapter", Status::Fail, e.to_string(),
                        "install a Vulkan driver (apt-get install mesa-vulkan-drivers gives lavapipe on the CPU)"),
    }
}

/// Bytes the loop's services preallocate in shared memory, roughly: every subscriber's
/// queue, the history and the publisher's loans, per service.
pub fn shm_needed_bytes(config: &RunConfig) -> u64 {
    let (w, h) = if config.width > 0 {
        (config.width, config.height)
    } else {
        (640, 480)
    };
    let frame = frame_layout(w, h, true).0 as u64;
    let frames = frame * (8 * FRAME_BUFFER as u64 + 1 + 2);
    let keyframes = frame * (4 * KEYFRAME_BUFFER_MAX as u64 + 2);
    frames + keyframes
}

fn shm(config: &RunConfig) -> Check {
    let path = c"/dev/shm";
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: statvfs fills the struct for a valid path
    if unsafe { libc::statvfs(path.as_ptr(), &mut s) } != 0 {
        return check(
            "shared memory",
            Status::Fail,
            "/dev/shm is not mounted",
            "mount a tmpfs on /dev/shm (iceoryx2's zero-copy services live there)",
        );
    }
    let size = s.f_blocks as u64 * s.f_frsize as u64;
    let free = s.f_bavail as u64 * s.f_frsize as u64;
    let need = shm_needed_bytes(config);
    let mib = |b: u64| b as f64 / (1024.0 * 1024.0);
    let found = format!(
        "/dev/shm {:.0} MiB, {:.0} MiB free; the configured services need about {:.0} MiB",
        mib(size),
        mib(free),
        mib(need)
    );
    if free < need {
        check("shared memory", Status::Fail, found,
              "enlarge /dev/shm (mount -o remount,size=512M /dev/shm; in Docker --shm-size=512m) or lower the frame size")
    } else if free < 2 * need {
        check(
            "shared memory",
            Status::Warn,
            found,
            "little headroom: a second runtime or camera source would not fit",
        )
    } else {
        check("shared memory", Status::Ok, found, "")
    }
}

fn stale_iceoryx2() -> Check {
    use iceoryx2::prelude::*;
    match NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
    {
        Ok(node) => {
            let n = vantage_sim_bridge::node::cleanup_dead_nodes(&node);
            check("iceoryx2", Status::Ok,
                  if n == 0 { "no stale resources".to_string() } else { format!("removed the stale resources of {n} dead node(s)") },
                  "")
        }
        Err(e) => check("iceoryx2", Status::Fail, format!("cannot create a node: {e:?}"),
                        "check that /dev/shm and /tmp/iceoryx2 are writable by this user (systemd: RemoveIPC=no, PrivateTmp=no)"),
    }
}

/// Where iceoryx2 0.10 keeps vantage's services: its files (static configs, node and
/// monitor files, event sockets) below its root path, and the shared-memory segments in
/// `/dev/shm` under its `iox2_` prefix. vantage loads no iceoryx2 config of its own, so
/// these are iceoryx2's defaults.
pub const IPC_PLACES: [(&str, &str); 2] = [("/tmp/iceoryx2", ""), ("/dev/shm", "iox2_")];

/// An iceoryx2 file another user could read or write, or that another user owns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExposedFile {
    pub path: std::path::PathBuf,
    pub mode: u32,
    pub uid: u32,
}

/// The iceoryx2 files in `places` (folder, name prefix) that are not private to this user:
/// a file (or socket) with any group or other permission bit, a folder that others may write
/// to without the sticky bit, or anything owned by another user. Folders readable by others
/// only reveal service names, not their contents, and are not listed.
pub fn exposed_ipc_files(places: &[(&str, &str)]) -> Vec<ExposedFile> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: getuid has no preconditions
    let me = unsafe { libc::getuid() };
    let mut out = Vec::new();
    let mut stack: Vec<std::path::PathBuf> = Vec::new();
    for (dir, prefix) in places {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                stack.push(e.path());
            }
        }
    }
    while let Some(p) = stack.pop() {
        let Ok(m) = std::fs::symlink_metadata(&p) else {
            continue;
        };
        let mode = m.mode() & 0o7777;
        let exposed = if m.is_dir() {
            for e in std::fs::read_dir(&p).into_iter().flatten().flatten() {
                stack.push(e.path());
            }
            mode & 0o022 != 0 && mode & 0o1000 == 0
        } else {
            mode & 0o077 != 0
        };
        if exposed || m.uid() != me {
            out.push(ExposedFile {
                path: p,
                mode,
                uid: m.uid(),
            });
        }
    }
    out
}

fn ipc_permissions() -> Check {
    let exposed = exposed_ipc_files(&IPC_PLACES);
    match exposed.first() {
        None => check(
            "ipc permissions",
            Status::Ok,
            "iceoryx2's segments and service files are private to this user (0600/0400)",
            "",
        ),
        Some(f) => check(
            "ipc permissions",
            Status::Warn,
            format!(
                "{} iceoryx2 file(s) another user could read or write or that another user owns, e.g. {} (mode {:o}, uid {})",
                exposed.len(),
                f.path.display(),
                f.mode,
                f.uid
            ),
            "run vantage and its camera source as one user; remove stale files of other users (or of a build with iceoryx2's dev_permissions feature) from /dev/shm and /tmp/iceoryx2 while nothing runs",
        ),
    }
}

fn opencv() -> Check {
    match opencv::core::get_version_string() {
        Ok(v) => {
            let parts: Vec<u32> = v.split('.').filter_map(|p| p.parse().ok()).collect();
            if parts.first().copied().unwrap_or(0) >= 4
                && (parts[0] > 4 || parts.get(1).copied().unwrap_or(0) >= 4)
            {
                check(
                    "opencv",
                    Status::Ok,
                    format!("OpenCV {v} (SIFT in the main module)"),
                    "",
                )
            } else {
                check(
                    "opencv",
                    Status::Fail,
                    format!("OpenCV {v}"),
                    "SIFT needs OpenCV ≥ 4.4: apt-get install libopencv-dev (Debian 12 has 4.6)",
                )
            }
        }
        Err(e) => check(
            "opencv",
            Status::Fail,
            e.to_string(),
            "apt-get install libopencv-dev",
        ),
    }
}

fn clock() -> Check {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_getres writes a timespec
    unsafe { libc::clock_getres(libc::CLOCK_MONOTONIC, &mut ts) };
    let ns = ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64;
    if ns <= 1_000 {
        check(
            "clock",
            Status::Ok,
            format!("CLOCK_MONOTONIC resolution {ns} ns"),
            "",
        )
    } else {
        check("clock", Status::Warn, format!("CLOCK_MONOTONIC resolution {ns} ns"),
              "a coarse clock blurs deadlines and latency figures; enable high-resolution timers in the kernel")
    }
}

fn realtime() -> Check {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes an rlimit
    unsafe { libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim) };
    let root = unsafe { libc::geteuid() } == 0;
    if root || lim.rlim_cur > 0 {
        check(
            "real-time scheduling",
            Status::Ok,
            format!(
                "allowed ({})",
                if root {
                    "root".to_string()
                } else {
                    format!("RLIMIT_RTPRIO {}", lim.rlim_cur)
                }
            ),
            "",
        )
    } else {
        check("real-time scheduling", Status::Warn, "not permitted (RLIMIT_RTPRIO 0)",
              "optional: the systemd unit's CPUSchedulingPolicy=fifo, or LimitRTPRIO=50 / an rtprio line in /etc/security/limits.conf")
    }
}

fn policy(config: &RunConfig) -> Check {
    if config.policy.kind != PolicyKind::Learned {
        return check(
            "policy",
            Status::Ok,
            format!("{:?} (no checkpoint needed)", config.policy.kind),
            "",
        );
    }
    let path = &crate::agents::learned::resolve_checkpoint(Path::new(&config.policy.checkpoint));
    match crate::agents::learned::LearnedPolicy::from_checkpoint(
        path,
        crate::agents::learned::Choice::Greedy,
        0,
    ) {
        Ok(p) => check("policy", Status::Ok,
                       format!("{} loads ({} parameters, {}×{} observation)", path.display(), p.arch().param_count(), p.arch().obs.width, p.arch().obs.height), ""),
        Err(e) => check("policy", Status::Fail, e.to_string(),
                        "point policy.checkpoint at a trained checkpoint folder (e.g. /usr/share/vantage/policies/goal_sector)"),
    }
}

/// Runs every check. `config` is the merged configuration, or the error that made it.
pub fn run(config: Result<&RunConfig, String>) -> Vec<Check> {
    let mut out = vec![
        vulkan_loader(),
        adapter(),
        stale_iceoryx2(),
        ipc_permissions(),
        opencv(),
        clock(),
        realtime(),
    ];
    match config {
        Ok(c) => {
            out.push(check("config", Status::Ok, "loads and validates", ""));
            out.push(shm(c));
            out.push(policy(c));
        }
        Err(e) => {
            out.push(check(
                "config",
                Status::Fail,
                e,
                "fix the key named (`vantage config show` lists every key and where it came from)",
            ));
            out.push(shm(&RunConfig::default()));
        }
    }
    out
}

pub fn table(checks: &[Check]) -> String {
    let mut s = String::new();
    for c in checks {
        let tag = match c.status {
            Status::Ok => "ok  ",
            Status::Warn => "warn",
            Status::Fail => "FAIL",
        };
        s.push_str(&format!("{tag}  {:<22} {}\n", c.name, c.found));
        if !c.fix.is_empty() {
            s.push_str(&format!("      {:<22} → {}\n", "", c.fix));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_config_and_a_missing_checkpoint_fail_with_a_fix() {
        let mut c = RunConfig::default();
        c.policy.kind = PolicyKind::Learned;
        c.policy.checkpoint = "/no/such/policy".into();
        let checks = run(Ok(&c));
        let p = checks.iter().find(|c| c.name == "policy").unwrap();
        assert_eq!(p.status, Status::Fail);
        assert!(
            p.found.contains("/no/such/policy") && !p.fix.is_empty(),
            "{p:?}"
        );
        let checks = run(Err("robot.toml: unknown key `rate_hx`".into()));
        let c = checks.iter().find(|c| c.name == "config").unwrap();
        assert_eq!(c.status, Status::Fail);
        assert!(table(&checks).contains("FAIL  config"));
        // the services of a 640×480 loop need tens of MiB: more than Docker's default 64 MiB
        let big = RunConfig {
            width: 640,
            height: 480,
            ..RunConfig::default()
        };
        assert!(shm_needed_bytes(&big) > 64 << 20);
    }
}

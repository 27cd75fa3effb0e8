//! What a running vantage exposes to the rest of the machine: `vantage run` and `vantage
//! sim` hold no network listener, and the shared memory and service files they make are
//! private to their user.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use vantage_runtime::doctor::{exposed_ipc_files, IPC_PLACES};
use vantage_sim_bridge::child::ChildGuard;

/// The socket inodes a process holds (`/proc/PID/fd/* -> socket:[INODE]`).
fn socket_inodes(pid: u32) -> Vec<u64> {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let link = std::fs::read_link(e.path()).ok()?;
            let l = link.to_str()?;
            l.strip_prefix("socket:[")?.strip_suffix(']')?.parse().ok()
        })
        .collect()
}

/// Network sockets in `/proc/net/*` that accept peers: TCP in LISTEN, and any bound UDP
/// socket (UDP has no listen state; a bound one receives from anyone). (table, local
/// address, inode).
fn listening() -> Vec<(String, String, u64)> {
    let mut out = Vec::new();
    for table in ["tcp", "tcp6", "udp", "udp6"] {
        let text = std::fs::read_to_string(format!("/proc/net/{table}")).unwrap_or_default();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() < 10 {
                continue;
            }
            let listens = if table.starts_with("tcp") {
                f[3] == "0A"
            } else {
                true
            };
            if let (true, Ok(inode)) = (listens, f[9].parse::<u64>()) {
                out.push((table.to_string(), f[1].to_string(), inode));
            }
        }
    }
    out
}

fn maps_shared_memory(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/maps"))
        .map(|m| m.contains("/dev/shm/iox2_"))
        .unwrap_or(false)
}

#[test]
fn run_and_sim_listen_on_no_network_socket_and_keep_their_ipc_private() {
    let prefix = vantage_testkit::unique_prefix("security");
    let bin = env!("CARGO_BIN_EXE_vantage");
    let quiet = |c: &mut Command| {
        c.env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::null());
    };
    let mut sim = Command::new(bin);
    sim.args([
        "sim", "--prefix", &prefix, "--width", "64", "--height", "64",
    ]);
    quiet(&mut sim);
    let sim = ChildGuard(sim.spawn().unwrap());
    let mut run = Command::new(bin);
    run.args([
        "run",
        "--prefix",
        &prefix,
        "--seconds",
        "60",
        "--policy",
        "frontier",
    ])
    .args([
        "--set",
        "width=64",
        "--set",
        "height=64",
        "--set",
        "source.wait_s=60",
    ]);
    quiet(&mut run);
    let run = ChildGuard(run.spawn().unwrap());
    let pids = [("vantage sim", sim.0.id()), ("vantage run", run.0.id())];

    // both up and connected: each has mapped iceoryx2's shared memory
    let deadline = Instant::now() + Duration::from_secs(90);
    while !pids.iter().all(|(_, p)| maps_shared_memory(*p)) {
        assert!(
            Instant::now() < deadline,
            "the processes did not come up in 90 s"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(2));

    let open = listening();
    for (what, pid) in pids {
        let mine = socket_inodes(pid);
        let found: Vec<_> = open.iter().filter(|(_, _, i)| mine.contains(i)).collect();
        assert!(found.is_empty(), "{what} listens on the network: {found:?}");
    }

    // every iceoryx2 file on the machine is private to its owner (and, on a test machine,
    // every one is ours)
    let exposed = exposed_ipc_files(&IPC_PLACES);
    assert!(
        exposed.is_empty(),
        "iceoryx2 files others could use: {exposed:?}"
    );
    assert!(
        Path::new("/tmp/iceoryx2").exists(),
        "the services' files were found"
    );
}

#[test]
fn exposed_ipc_files_are_found() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let private = dir.path().join("iox2_private");
    let open = dir.path().join("iox2_open");
    let other = dir.path().join("unrelated");
    for p in [&private, &open, &other] {
        std::fs::write(p, b"x").unwrap();
    }
    std::fs::set_permissions(&private, std::fs::Permissions::from_mode(0o600)).unwrap();
    std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o666)).unwrap();
    std::fs::set_permissions(&other, std::fs::Permissions::from_mode(0o666)).unwrap();
    let d = dir.path().to_str().unwrap();
    let found = exposed_ipc_files(&[(d, "iox2_")]);
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0].path, open);
    assert_eq!(found[0].mode, 0o666);
}

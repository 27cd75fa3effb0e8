//! Frame transport: one-way latency of a payload between two processes over iceoryx2
//! `ipc` shared memory, against a Unix domain socket (between two processes too) and a
//! crossbeam channel (between two threads: it cannot cross a process), in the same run.
//! Ping-pong of equal-sized messages, as iceoryx2's own benchmark does; one-way = RTT / 2.
//!
//! Two modes: `untouched` — no user code writes or reads the payload (what iceoryx2's
//! published 0.1–0.3 µs measure; the socket still copies it twice in the kernel) — and
//! `touched` — the sender writes every byte and the receiver reads every byte and checks a
//! checksum (the fair comparison for a consumer that uses the pixels).

use anyhow::{bail, Context, Result};
use iceoryx2::prelude::*;
use serde::Serialize;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Command, Stdio};
use std::time::Instant;
use vantage_sim_bridge::child::ChildGuard;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    Iceoryx2,
    UnixSocket,
    Crossbeam,
}

#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub transport: Transport,
    pub bytes: usize,
    pub touched: bool,
    pub samples: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    /// This row's p50 over iceoryx2's p50 at the same size and mode.
    pub p50_vs_iceoryx2: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TransportBench {
    pub machine: String,
    pub iceoryx2: &'static str,
    pub rows: Vec<Row>,
}

/// Fills `buf` from `seed` (the sender's write) and returns its checksum.
fn fill(buf: &mut [u8], seed: u64) -> u64 {
    let mut sum = 0u64;
    for (i, b) in buf.iter_mut().enumerate() {
        *b = (i as u64 ^ seed) as u8;
        sum = sum.wrapping_add(*b as u64);
    }
    sum
}

fn checksum(buf: &[u8]) -> u64 {
    buf.iter().fold(0u64, |s, &b| s.wrapping_add(b as u64))
}

fn percentiles(mut ns: Vec<u64>) -> (f64, f64, f64, f64) {
    ns.sort_unstable();
    let at = |q: f64| ns[((ns.len() as f64 - 1.0) * q).round() as usize] as f64 / 1000.0;
    (
        at(0.5),
        at(0.99),
        at(0.999),
        *ns.last().unwrap_or(&0) as f64 / 1000.0,
    )
}

fn spawn_peer(
    exe: &std::path::Path,
    kind: &str,
    name: &str,
    bytes: usize,
    n: usize,
    touched: bool,
) -> Result<ChildGuard> {
    let mut c = Command::new(exe);
    c.args(["bench", "transport-peer", "--kind", kind, "--name", name])
        .args([
            "--bytes",
            &bytes.to_string(),
            "--iterations",
            &n.to_string(),
        ])
        .stdout(Stdio::null());
    if touched {
        c.arg("--touched");
    }
    Ok(ChildGuard(
        c.spawn().context("spawning the benchmark peer")?,
    ))
}

type Slices = (
    iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
    iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
);

fn iox_ports(
    node: &Node<ipc::Service>,
    name: &str,
    send: &str,
    recv: &str,
    bytes: usize,
) -> Result<Slices> {
    let open = |suffix: &str| -> Result<_> {
        node.service_builder(&ServiceName::new(&format!("{name}/{suffix}"))?)
            .publish_subscribe::<[u8]>()
            .subscriber_max_buffer_size(1)
            .history_size(0)
            .max_publishers(1)
            .max_subscribers(1)
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
    };
    let publisher = open(send)?
        .publisher_builder()
        .initial_max_slice_len(bytes)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let subscriber = open(recv)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok((publisher, subscriber))
}

/// Sends one message (written when `touched`) and returns the checksum written.
fn iox_send(
    p: &iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
    bytes: usize,
    touched: bool,
    seed: u64,
) -> Result<u64> {
    let sample = p
        .loan_slice_uninit(bytes)
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    // SAFETY: u8 has no invalid values; untouched payloads are never read by anyone
    let mut sample = unsafe { sample.assume_init() };
    let sum = if touched {
        fill(sample.payload_mut(), seed)
    } else {
        0
    };
    sample.send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(sum)
}

/// Spins until a message arrives; reads it (checksum) when `touched`.
fn iox_recv(
    s: &iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
    touched: bool,
) -> Result<u64> {
    loop {
        if let Some(sample) = s.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            return Ok(if touched {
                checksum(sample.payload())
            } else {
                0
            });
        }
        std::hint::spin_loop();
    }
}

fn bench_iceoryx2(
    exe: &std::path::Path,
    bytes: usize,
    n: usize,
    touched: bool,
) -> Result<Vec<u64>> {
    let name = format!(
        "vantage-bench/transport/{}-{bytes}-{touched}",
        std::process::id()
    );
    let node = NodeBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let (ping, pong) = iox_ports(&node, &name, "ping", "pong", bytes)?;
    let _peer = spawn_peer(exe, "iceoryx2", &name, bytes, n, touched)?;
    // the peer is up when it answers a first ping
    let start = Instant::now();
    loop {
        iox_send(&ping, bytes, touched, 0)?;
        std::thread::sleep(std::time::Duration::from_millis(5));
        if pong
            .receive()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
            .is_some()
        {
            break;
        }
        if start.elapsed().as_secs() > 20 {
            bail!("the iceoryx2 benchmark peer did not answer");
        }
    }
    while pong
        .receive()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?
        .is_some()
    {}
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let t0 = Instant::now();
        let sent = iox_send(&ping, bytes, touched, i as u64)?;
        let sum = iox_recv(&pong, touched)?;
        out.push(t0.elapsed().as_nanos() as u64 / 2);
        if sum != sent {
            bail!("iceoryx2: the echo of message {i} arrived corrupted");
        }
    }
    Ok(out)
}

fn bench_socket(exe: &std::path::Path, bytes: usize, n: usize, touched: bool) -> Result<Vec<u64>> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("bench.sock");
    let listener = UnixListener::bind(&path)?;
    let _peer = spawn_peer(
        exe,
        "unix-socket",
        &path.to_string_lossy(),
        bytes,
        n,
        touched,
    )?;
    let (mut stream, _) = listener.accept()?;
    let mut tx = vec![0u8; bytes];
    let mut rx = vec![0u8; bytes];
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let t0 = Instant::now();
        let sent = if touched { fill(&mut tx, i as u64) } else { 0 };
        stream.write_all(&tx)?;
        stream.read_exact(&mut rx)?;
        let sum = if touched { checksum(&rx) } else { 0 };
        out.push(t0.elapsed().as_nanos() as u64 / 2);
        if sum != sent {
            bail!("unix socket: the echo of message {i} arrived corrupted");
        }
    }
    Ok(out)
}

fn bench_crossbeam(bytes: usize, n: usize, touched: bool) -> Result<Vec<u64>> {
    let (to_peer, peer_rx) = crossbeam_channel::bounded::<Vec<u8>>(1);
    let (to_main, main_rx) = crossbeam_channel::bounded::<Vec<u8>>(1);
    let peer = std::thread::spawn(move || {
        for _ in 0..n {
            let Ok(buf) = peer_rx.recv() else { return };
            if touched {
                std::hint::black_box(checksum(&buf));
            }
            if to_main.send(buf).is_err() {
                return;
            }
        }
    });
    // one buffer travels back and forth: ownership moves, the bytes do not
    let mut buf = vec![0u8; bytes];
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let t0 = Instant::now();
        let sent = if touched { fill(&mut buf, i as u64) } else { 0 };
        to_peer.send(buf)?;
        buf = main_rx.recv()?;
        let sum = if touched { checksum(&buf) } else { 0 };
        out.push(t0.elapsed().as_nanos() as u64 / 2);
        if sum != sent {
            bail!("crossbeam: message {i} arrived corrupted");
        }
    }
    peer.join()
        .map_err(|_| anyhow::anyhow!("crossbeam peer panicked"))?;
    Ok(out)
}

/// The peer process: echoes messages (iceoryx2: until the parent ends it; the socket: `n`).
pub fn peer(kind: Transport, name: &str, bytes: usize, n: usize, touched: bool) -> Result<()> {
    match kind {
        Transport::Iceoryx2 => {
            let node = NodeBuilder::new()
                .create::<ipc::Service>()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let (pong, ping) = iox_ports(&node, name, "pong", "ping", bytes)?;
            // echo every ping (start-up ones included) until the parent ends this process;
            // touched: read every byte and write it into the reply
            loop {
                let sample = loop {
                    if let Some(s) = ping.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
                        break s;
                    }
                    std::hint::spin_loop();
                };
                let reply = pong
                    .loan_slice_uninit(bytes)
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
                let reply = if touched {
                    reply.write_from_slice(sample.payload())
                } else {
                    // SAFETY: u8 has no invalid values; untouched payloads are never read
                    unsafe { reply.assume_init() }
                };
                drop(sample);
                reply.send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            }
        }
        Transport::UnixSocket => {
            let mut s = UnixStream::connect(name)?;
            let mut buf = vec![0u8; bytes];
            for _ in 0..n {
                s.read_exact(&mut buf)?;
                if touched {
                    std::hint::black_box(checksum(&buf));
                }
                s.write_all(&buf)?;
            }
            Ok(())
        }
        Transport::Crossbeam => bail!("crossbeam runs in threads, not a peer process"),
    }
}

pub fn run(sizes: &[usize], iterations: usize) -> Result<TransportBench> {
    let exe = std::env::current_exe()?;
    let mut rows = Vec::new();
    for &touched in &[false, true] {
        for &bytes in sizes {
            let n = if bytes >= 1 << 20 {
                iterations.div_ceil(4).max(20)
            } else {
                iterations
            };
            let mut base = None;
            for t in [
                Transport::Iceoryx2,
                Transport::UnixSocket,
                Transport::Crossbeam,
            ] {
                let samples = match t {
                    Transport::Iceoryx2 => bench_iceoryx2(&exe, bytes, n, touched)?,
                    Transport::UnixSocket => bench_socket(&exe, bytes, n, touched)?,
                    Transport::Crossbeam => bench_crossbeam(bytes, n, touched)?,
                };
                // the first tenth is warm-up
                let samples = samples[n / 10..].to_vec();
                let (p50, p99, p999, max) = percentiles(samples.clone());
                let b = *base.get_or_insert(p50);
                rows.push(Row {
                    transport: t,
                    bytes,
                    touched,
                    samples: samples.len(),
                    p50_us: p50,
                    p99_us: p99,
                    p999_us: p999,
                    max_us: max,
                    p50_vs_iceoryx2: if b > 0.0 { p50 / b } else { f64::NAN },
                });
            }
        }
    }
    Ok(TransportBench {
        machine: super::machine(),
        iceoryx2: "0.10",
        rows,
    })
}

fn size(b: usize) -> String {
    if b >= 1 << 20 {
        format!("{} MiB", b >> 20)
    } else if b >= 1 << 10 {
        format!("{} KiB", b >> 10)
    } else {
        format!("{b} B")
    }
}

pub fn table(b: &TransportBench) -> String {
    let mut s = format!(
        "machine: {}\none-way latency, µs (ping-pong RTT / 2)\n",
        b.machine
    );
    s.push_str(&format!(
        "{:<10} {:<12} {:>8} {:>9} {:>9} {:>9} {:>9} {:>8}\n",
        "mode", "transport", "size", "p50", "p99", "p99.9", "max", "×iox2"
    ));
    for r in &b.rows {
        s.push_str(&format!(
            "{:<10} {:<12} {:>8} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>8.2}\n",
            if r.touched { "touched" } else { "untouched" },
            format!("{:?}", r.transport).to_lowercase(),
            size(r.bytes),
            r.p50_us,
            r.p99_us,
            r.p999_us,
            r.max_us,
            r.p50_vs_iceoryx2
        ));
    }
    s
}

/// p50 against payload size (log₂ bytes), one panel per mode.
pub fn plot(path: &std::path::Path, b: &TransportBench) -> Result<()> {
    let panel = |touched: bool| crate::chart::Panel {
        title: format!(
            "median latency, payload {}",
            if touched { "touched" } else { "untouched" }
        ),
        x: crate::chart::Axis::log("payload (bytes)"),
        y: crate::chart::Axis::log("p50 latency (µs)"),
        lines: [
            Transport::Iceoryx2,
            Transport::UnixSocket,
            Transport::Crossbeam,
        ]
        .iter()
        .map(|t| {
            (
                format!("{t:?}").to_lowercase(),
                b.rows
                    .iter()
                    .filter(|r| r.transport == *t && r.touched == touched)
                    .map(|r| (r.bytes as f64, r.p50_us))
                    .collect(),
            )
        })
        .collect(),
    };
    crate::chart::multi_png(path, &[panel(false), panel(true)], 2)
}

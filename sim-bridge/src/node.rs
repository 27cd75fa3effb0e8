//! One way every vantage process makes its iceoryx2 node, and one error for the ports built
//! on it (iceoryx2 gives each builder its own error type; we keep their text).

use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::prelude::SignalHandlingMode;
use iceoryx2::service::Service;
use thiserror::Error;

/// An iceoryx2 node or port that could not be made or used.
#[derive(Debug, Error)]
#[error("iceoryx2: {0}")]
pub struct PortError(pub String);

/// Any iceoryx2 error as a [`PortError`], for `.map_err(port)?`.
pub fn port<E: std::fmt::Debug>(e: E) -> PortError {
    PortError(format!("{e:?}"))
}

type Factory<S, P, H> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, P, H>;
type Subscriber<S, P, H> = iceoryx2::port::subscriber::Subscriber<S, P, H>;
type Publisher<S, P, H> = iceoryx2::port::publisher::Publisher<S, P, H>;

/// What a publish-subscribe service's payload must be (a message, or a slice of bytes).
pub trait Payload: iceoryx2::prelude::IceoryxSend + std::fmt::Debug {}
impl<T: iceoryx2::prelude::IceoryxSend + std::fmt::Debug + ?Sized> Payload for T {}

/// What its user header must be.
pub trait Header: iceoryx2::prelude::ZeroCopySend + std::fmt::Debug {}
impl<T: iceoryx2::prelude::ZeroCopySend + std::fmt::Debug> Header for T {}

/// A subscriber on `service` (a factory of the wire's `open_*_service`) with iceoryx2's
/// defaults.
pub fn subscriber<S: Service, P: Payload + ?Sized, H: Header>(
    service: &Factory<S, P, H>,
) -> Result<Subscriber<S, P, H>, PortError> {
    service.subscriber_builder().create().map_err(port)
}

/// A publisher on `service` with iceoryx2's defaults (a payload of fixed size: a slice
/// payload wants its maximum length set).
pub fn publisher<S: Service, P: Payload + ?Sized, H: Header>(
    service: &Factory<S, P, H>,
) -> Result<Publisher<S, P, H>, PortError> {
    service.publisher_builder().create().map_err(port)
}

/// A node for one of vantage's ports: signals are left to the process (the loop and the
/// bridge install their own Ctrl-C handling), and the resources of nodes whose processes
/// died (a killed camera driver, a crashed bridge) are removed first, so a restart finds
/// its services clean.
pub fn node<S: Service>() -> Result<Node<S>, PortError> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(port)?;
    let cleaned = cleanup_dead_nodes(&node);
    if cleaned > 0 {
        tracing::info!("removed stale iceoryx2 resources of {cleaned} dead node(s)");
    }
    restrict_global_segment();
    Ok(node)
}

/// iceoryx2 0.10 makes every service segment and file private to its user (0600/0400),
/// but creates its node counter, `/dev/shm/iox2_*.global_mgmt` (4 bytes), readable and
/// writable by every user, so that nodes of all users share one count. On a robot, another
/// user writing it could disturb our nodes' ids: once it exists and is ours, it is made
/// private. (Another user's iceoryx2 then cannot make nodes in this domain — as intended.)
pub fn restrict_global_segment() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    // SAFETY: getuid has no preconditions
    let me = unsafe { libc::getuid() };
    for e in std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
    {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with("iox2_") && name.ends_with(".global_mgmt")) {
            continue;
        }
        let Ok(m) = e.metadata() else { continue };
        if m.uid() == me && m.mode() & 0o077 != 0 {
            let private = std::fs::Permissions::from_mode(0o600);
            if let Err(err) = std::fs::set_permissions(e.path(), private) {
                tracing::warn!("could not make {} private: {err}", e.path().display());
            }
        }
    }
}

/// Removes shared-memory resources left by nodes of crashed processes; returns how many
/// dead nodes were cleaned (`vantage doctor` reports it).
pub fn cleanup_dead_nodes<S: Service>(node: &Node<S>) -> u64 {
    node.try_cleanup_dead_nodes().cleanups
}

/// A service prefix `vantage-{owner}/…` unique to this process and call, so environments
/// in one process (training, evaluation) and tests running side by side never share
/// iceoryx2 resources.
pub fn unique_prefix(owner: &str) -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!(
        "vantage-{owner}/{}-{}-{nanos}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

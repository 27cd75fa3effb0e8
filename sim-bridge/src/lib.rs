//! vantage-sim-bridge: the wire types every process shares, the embedded simulator, and the
//! bridge server that publishes its frames and takes actions, and the control client that
//! drives a bridge in another process.

pub mod assets;
pub mod child;
pub mod control;
pub mod node;
pub mod server;
pub mod sim;
pub mod wire;

//! vantage-sim-bridge: the wire types every process shares, the embedded simulator, and the
//! bridge server that publishes its frames and takes actions.

pub mod server;
pub mod sim;
pub mod wire;

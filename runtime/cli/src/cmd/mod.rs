//! One module per command.

#[cfg(feature = "lab")]
pub mod bench;
pub mod config;
#[cfg(feature = "lab")]
pub mod curves;
pub mod render;
pub mod run;
pub mod sim;
pub mod view;

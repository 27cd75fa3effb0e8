//! vantage-recon: 3D Gaussian Splatting for the mapper, and the image metrics it is judged by.

pub mod adam;
pub mod cpu;
pub mod gaussians;
pub mod gpu;
pub mod loss;
pub mod mapper;
pub mod metrics;
pub mod ply;
pub mod sh;

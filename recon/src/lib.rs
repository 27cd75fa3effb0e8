//! vantage-recon: 3D Gaussian Splatting for the mapper, and the image metrics it is judged by.

pub mod cpu;
pub mod gaussians;
pub mod metrics;

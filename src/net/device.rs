//! The compute device a command runs on, from [`DEVICE_VAR`]: Burn's `flex` CPU backend by
//! default, in a build with the `wgpu` feature the default wgpu adapter, and in one with the
//! `cuda` feature the first CUDA device.

use crate::error::{Error, Result};
use burn::prelude::Device;

/// The environment variable that picks the device: `flex` (or unset), `wgpu` or `cuda`.
pub const DEVICE_VAR: &str = "OPAL_DEVICE";

/// The device [`DEVICE_VAR`] asks for and its name for summary lines (which also says when
/// [`super::ops::generic_ops`] replaces flex's own operations); `wgpu` or `cuda` in a build
/// without that feature, or another value, is an error.
pub fn device_from_env() -> Result<(Device, &'static str)> {
    match std::env::var(DEVICE_VAR).as_deref() {
        Err(_) | Ok("" | "flex") if super::ops::generic_ops() => Ok((Device::flex(), "flex, Burn's generic layers")),
        Err(_) | Ok("" | "flex") => Ok((Device::flex(), "flex")),
        #[cfg(feature = "wgpu")]
        Ok("wgpu") => Ok((Device::wgpu(burn::tensor::DeviceKind::DefaultDevice), "wgpu")),
        #[cfg(not(feature = "wgpu"))]
        Ok("wgpu") => Err(Error::Usage(format!("{DEVICE_VAR}=wgpu: this build has no wgpu feature (--features wgpu)"))),
        #[cfg(feature = "cuda")]
        Ok("cuda") => Ok((Device::cuda(0), "cuda")),
        #[cfg(not(feature = "cuda"))]
        Ok("cuda") => Err(Error::Usage(format!("{DEVICE_VAR}=cuda: this build has no cuda feature (--features cuda)"))),
        Ok(other) => Err(Error::Usage(format!("{DEVICE_VAR}={other}: expected flex, wgpu or cuda"))),
    }
}

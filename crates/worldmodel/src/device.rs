//! Picking a burn device at run time from a string.

use crate::{Result, WmError};
use burn::tensor::Device;

/// Parses a device name into a burn [`Device`] (without autodiff).
///
/// - `cpu` or `flex`: burn's pure-Rust Flex CPU backend (always available);
/// - `cubecl-cpu`: cubecl's MLIR/LLVM-compiled CPU backend (cargo feature `cubecl-cpu`);
/// - `cuda` or `cuda:N`: CUDA device N, default 0 (cargo feature `cuda`).
pub fn parse_device(name: &str) -> Result<Device> {
    let lower = name.trim().to_ascii_lowercase();
    let err = |reason: &str| WmError::Device {
        name: name.to_string(),
        reason: reason.to_string(),
    };
    match lower.as_str() {
        "cpu" | "flex" => Ok(Device::flex()),
        "cubecl-cpu" => {
            #[cfg(feature = "cubecl-cpu")]
            return Ok(Device::cpu());
            #[cfg(not(feature = "cubecl-cpu"))]
            Err(err("built without the `cubecl-cpu` feature"))
        }
        _ if lower == "cuda" || lower.starts_with("cuda:") => {
            let index: usize = match lower.strip_prefix("cuda:") {
                None => 0,
                Some(i) => i
                    .parse()
                    .map_err(|_| err("expected cuda:N with N a device index"))?,
            };
            #[cfg(feature = "cuda")]
            return Ok(Device::cuda(index));
            #[cfg(not(feature = "cuda"))]
            {
                let _ = index;
                Err(err("built without the `cuda` feature"))
            }
        }
        _ => Err(err("unknown device; expected cpu, cubecl-cpu or cuda:N")),
    }
}

/// The autodiff-enabled version of a device, used for training.
pub fn training_device(device: &Device) -> Device {
    device.clone().autodiff()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_cpu_and_rejects_unknown() {
        assert!(parse_device("cpu").is_ok());
        assert!(parse_device("Flex").is_ok());
        let e = parse_device("tpu").unwrap_err().to_string();
        assert!(e.contains("tpu"), "{e}");
        assert!(parse_device("cuda:x").is_err());
        #[cfg(not(feature = "cuda"))]
        assert!(parse_device("cuda:0").is_err());
    }
}

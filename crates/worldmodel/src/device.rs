//! Picking a burn device at run time from a string.

use crate::{Result, WmError};
use burn::tensor::Device;

/// Parses a device name into a burn [`Device`] (without autodiff).
///
/// - `cpu` or `flex`: burn's pure-Rust Flex CPU backend (always available);
/// - `cubecl-cpu`: cubecl's MLIR/LLVM-compiled CPU backend (cargo feature `cubecl-cpu`);
/// - `cuda` or `cuda:N`: CUDA device N, default 0 (cargo feature `cuda`);
/// - `wgpu`: the best GPU adapter wgpu finds (Vulkan, Metal or DX12; a discrete GPU first),
///   `wgpu:N`: the N-th adapter of [`wgpu_adapters`] (cargo feature `wgpu`). An adapter
///   that is not there is an error listing those that are.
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
        _ if lower == "wgpu" || lower.starts_with("wgpu:") => {
            let index: Option<usize> = match lower.strip_prefix("wgpu:") {
                None => None,
                Some(i) => Some(
                    i.parse()
                        .map_err(|_| err("expected wgpu:N with N an adapter index"))?,
                ),
            };
            wgpu_device(index).map_err(|reason| err(&reason))
        }
        _ => Err(err(
            "unknown device; expected cpu, cubecl-cpu, cuda:N, wgpu or wgpu:N",
        )),
    }
}

/// The wgpu adapter `index` (or the default adapter), or why there is none.
#[cfg(feature = "wgpu")]
fn wgpu_device(index: Option<usize>) -> std::result::Result<Device, String> {
    let devices = Device::enumerate(burn::tensor::DeviceType::Wgpu).into_vec();
    if devices.is_empty() {
        return Err(
            "wgpu found no GPU adapter (no Vulkan, Metal or DX12 driver); on Linux \
             without a GPU, Mesa's software Vulkan (Debian: mesa-vulkan-drivers) provides one"
                .into(),
        );
    }
    match index {
        None => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        Some(i) => devices.get(i).cloned().ok_or_else(|| {
            let names = adapter_names(&devices);
            let listed: Vec<String> = names
                .iter()
                .enumerate()
                .map(|(k, name)| format!("wgpu:{k} = {name}"))
                .collect();
            format!(
                "no wgpu adapter {i}; found {}: {}",
                names.len(),
                listed.join(", ")
            )
        }),
    }
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device(_index: Option<usize>) -> std::result::Result<Device, String> {
    Err(
        "built without the `wgpu` feature; build with `cargo build --release --features wgpu`"
            .into(),
    )
}

/// Each device's name as the adapter reports it.
#[cfg(feature = "wgpu")]
fn adapter_names(devices: &[Device]) -> Vec<String> {
    devices
        .iter()
        .map(|d| {
            d.identity()
                .map_or_else(|| "unnamed adapter".to_string(), |id| id.name)
        })
        .collect()
}

/// The names of the GPU adapters wgpu finds on this machine, in `wgpu:N` order (empty
/// without the `wgpu` feature). Opens each adapter.
pub fn wgpu_adapters() -> Vec<String> {
    #[cfg(feature = "wgpu")]
    return adapter_names(&Device::enumerate(burn::tensor::DeviceType::Wgpu).into_vec());
    #[cfg(not(feature = "wgpu"))]
    Vec::new()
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
        assert!(parse_device("wgpu:x").is_err());
        #[cfg(not(feature = "wgpu"))]
        {
            let e = parse_device("wgpu").unwrap_err().to_string();
            assert!(e.contains("--features wgpu"), "{e}");
            assert!(wgpu_adapters().is_empty());
        }
    }

    #[cfg(feature = "wgpu")]
    #[test]
    fn a_missing_wgpu_adapter_names_those_found() {
        let found = wgpu_adapters().len();
        let e = parse_device(&format!("wgpu:{}", found + 3))
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("no wgpu adapter {}", found + 3)), "{e}");
        if found > 0 {
            assert!(e.contains("wgpu:0 = "), "{e}");
            assert!(parse_device("wgpu:0").is_ok());
        }
    }
}

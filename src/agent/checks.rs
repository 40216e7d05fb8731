//! Set-up checks before an agent is built: the device named and whether libtorch has it,
//! the host memory its networks need, and whether the conv stack fits the image.

use tch::Device;

use super::{AgentConfig, AgentError, networks};

/// Every conv layer's input must hold the kernel (libtorch refuses otherwise): checks that
/// the conv stack of `cfg` fits an image of `height` x `width`.
pub fn check_conv_stack(cfg: &AgentConfig, height: usize, width: usize) -> Result<(), AgentError> {
    let k = cfg.conv_kernel as i64;
    let mut inputs = vec![(height as i64, width as i64)];
    inputs.extend(networks::conv_sizes(cfg, height, width));
    inputs.pop();
    match inputs
        .iter()
        .enumerate()
        .find(|(_, (h, w))| *h < k || *w < k)
    {
        Some((i, (h, w))) => Err(AgentError::Config(format!(
            "image {height}x{width} is too small for the conv stack (kernel {k}, strides {:?}): \
             conv layer {} would get a {h}x{w} input",
            cfg.conv_strides,
            i + 1
        ))),
        None => Ok(()),
    }
}

/// Bytes of host memory per network parameter, counted generously, on the CPU: the fp32
/// value, its gradient, Adam's two moments, a target copy and the bf16 copies of the
/// products.
pub const BYTES_PER_PARAM: u64 = 24;

/// Bytes of host memory per parameter where the networks live on a GPU: their initial values
/// are made in host memory and copied over.
const HOST_BYTES_PER_PARAM_STAGED: u64 = 8;

/// Refuses networks of `numel` parameters on `device` whose host memory would not fit in
/// `available` bytes (`None`: not known, not checked).
pub fn check_memory(numel: i64, device: Device, available: Option<u64>) -> Result<(), AgentError> {
    let per = if device == Device::Cpu {
        BYTES_PER_PARAM
    } else {
        HOST_BYTES_PER_PARAM_STAGED
    };
    let need = (numel.max(0) as u64).saturating_mul(per);
    match available {
        Some(avail) if need > avail => Err(AgentError::Config(format!(
            "the networks have {numel} parameters, about {:.2} GB of memory {}, more than the \
             {:.2} GB available; use a smaller agent.hidden (or agent.trunk_dim, \
             agent.conv_filters)",
            need as f64 / 1e9,
            if device == Device::Cpu {
                "with their gradients, Adam moments and target copies"
            } else {
                "to make their initial values in"
            },
            avail as f64 / 1e9
        ))),
        _ => Ok(()),
    }
}

/// Parses `auto`, `cpu`, `cuda` or `cuda:N`. `auto` is CUDA when available, else CPU;
/// asking for CUDA where there is none is an error.
pub fn parse_device(s: &str) -> Result<Device, AgentError> {
    match device_name(s)? {
        DeviceName::Auto => Ok(Device::cuda_if_available()),
        DeviceName::Cpu => Ok(Device::Cpu),
        DeviceName::Cuda(i) => check_device(Device::Cuda(i)),
    }
}

/// A device as named in a config, before the machine is asked whether it has it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceName {
    /// CUDA device 0 where there is one, else the CPU.
    Auto,
    /// The CPU.
    Cpu,
    /// CUDA device N.
    Cuda(usize),
}

/// Reads a device name (`auto`, `cpu`, `cuda`, `gpu` or `cuda:N`, any case) without asking
/// the machine, so that a config written for another machine can be checked here.
pub fn device_name(s: &str) -> Result<DeviceName, AgentError> {
    let s = s.trim().to_ascii_lowercase();
    match s.as_str() {
        "auto" => Ok(DeviceName::Auto),
        "cpu" => Ok(DeviceName::Cpu),
        "cuda" | "gpu" => Ok(DeviceName::Cuda(0)),
        _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(i)) => Ok(DeviceName::Cuda(i)),
            _ => Err(AgentError::Device(format!(
                "unknown device {s:?}; use auto, cpu, cuda or cuda:N"
            ))),
        },
    }
}

/// `device` when libtorch can use it: the CPU, or a CUDA device it sees.
pub fn check_device(device: Device) -> Result<Device, AgentError> {
    match device {
        Device::Cuda(i)
            if !(tch::Cuda::is_available() && i < tch::Cuda::device_count() as usize) =>
        {
            Err(AgentError::Device(format!(
                "cuda:{i} requested but libtorch sees {} CUDA device(s) (CPU-only libtorch or no GPU); use --device cpu or auto",
                if tch::Cuda::is_available() {
                    tch::Cuda::device_count()
                } else {
                    0
                }
            )))
        }
        d => Ok(d),
    }
}

//! What the hardware and this process offer, as Linux and the CUDA driver report it: CPU
//! flags and model (/proc/cpuinfo), CUDA compute capability (the driver library), available
//! memory (/proc/meminfo), this process's peak memory (/proc/self/status) and the shared
//! libraries it loaded (/proc/self/maps). Each reader gives `None` (or nothing) where the
//! information cannot be read.

use std::path::PathBuf;

/// The feature flags of the first CPU in /proc/cpuinfo (its first `flags` line); empty where
/// it cannot be read.
pub fn cpu_flags() -> Vec<String> {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("flags"))
                .map(|l| l.split_whitespace().map(String::from).collect())
        })
        .unwrap_or_default()
}

/// True when /proc/cpuinfo lists `avx512_bf16` or `amx_bf16`.
pub fn cpu_has_fast_bf16() -> bool {
    cpu_flags()
        .iter()
        .any(|f| f == "avx512_bf16" || f == "amx_bf16")
}

/// The CPU model name from /proc/cpuinfo.
pub fn cpu_model() -> Option<String> {
    let t = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    t.lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map(|s| s.trim().to_string())
}

/// Compute capability (major, minor) of CUDA device `ordinal`, asked of the CUDA driver
/// library (`libcuda.so.1`, which a CUDA build of libtorch loads anyway). `None` where there
/// is no driver, no such device, or the driver reports an error.
pub fn cuda_compute_capability(ordinal: usize) -> Option<(i32, i32)> {
    compute_capability_via("libcuda.so.1", ordinal)
}

/// [`cuda_compute_capability`] through the driver library at `lib` (a name the dynamic linker
/// resolves, or a path).
pub fn compute_capability_via(lib: &str, ordinal: usize) -> Option<(i32, i32)> {
    // cuda.h: CUresult cuInit(unsigned int); CUresult cuDeviceGet(CUdevice*, int);
    // CUresult cuDeviceGetAttribute(int*, CUdevice_attribute, CUdevice); CUdevice is an int,
    // CUresult 0 is CUDA_SUCCESS, attributes 75/76 are the compute capability major/minor.
    type CuInit = unsafe extern "C" fn(u32) -> i32;
    type CuDeviceGet = unsafe extern "C" fn(*mut i32, i32) -> i32;
    type CuDeviceGetAttribute = unsafe extern "C" fn(*mut i32, i32, i32) -> i32;
    const CAPABILITY_MAJOR: i32 = 75;
    const CAPABILITY_MINOR: i32 = 76;
    let ordinal = i32::try_from(ordinal).ok()?;
    // SAFETY: the symbols are the driver API's entry points with the signatures above; the
    // library stays loaded while they are called.
    unsafe {
        let lib = libloading::Library::new(lib).ok()?;
        let init: libloading::Symbol<CuInit> = lib.get(b"cuInit\0").ok()?;
        let get: libloading::Symbol<CuDeviceGet> = lib.get(b"cuDeviceGet\0").ok()?;
        let attr: libloading::Symbol<CuDeviceGetAttribute> =
            lib.get(b"cuDeviceGetAttribute\0").ok()?;
        if init(0) != 0 {
            return None;
        }
        let mut dev = 0i32;
        if get(&mut dev, ordinal) != 0 {
            return None;
        }
        let (mut major, mut minor) = (0i32, 0i32);
        if attr(&mut major, CAPABILITY_MAJOR, dev) != 0
            || attr(&mut minor, CAPABILITY_MINOR, dev) != 0
        {
            return None;
        }
        Some((major, minor))
    }
}

/// True for a compute capability (major, minor) that computes bf16 natively: 8.0 or later.
/// Earlier GPUs (Volta, Turing: V100, T4) lack bf16 tensor cores, so `auto` keeps them in fp32.
pub fn capability_has_fast_bf16((major, _minor): (i32, i32)) -> bool {
    major >= 8
}

/// True when CUDA device `ordinal` computes bf16 natively ([`capability_has_fast_bf16`]).
pub fn cuda_has_fast_bf16(ordinal: usize) -> bool {
    cuda_compute_capability(ordinal).is_some_and(capability_has_fast_bf16)
}

/// `MemAvailable` from `/proc/meminfo` in bytes; `None` where it cannot be read.
pub fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    parse_mem_available(&text)
}

fn parse_mem_available(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let mut parts = line["MemAvailable:".len()..].split_whitespace();
    let value: u64 = parts.next()?.parse().ok()?;
    match parts.next() {
        Some("kB") | Some("KB") | Some("kb") => value.checked_mul(1024),
        None => Some(value),
        Some(_) => None,
    }
}

/// Peak resident memory of this process (VmHWM), bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Path of a shared object mapped into this process, from /proc/self/maps.
pub fn loaded_library_path(name: &str) -> Option<PathBuf> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .find(|p| p.rsplit('/').next().is_some_and(|f| f.starts_with(name)))
        .map(PathBuf::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds a stand-in for the CUDA driver library with the three entry points that
    /// [`compute_capability_via`] calls, in the signatures of cuda.h, reporting `devices`
    /// devices of capability `major.minor`, or failing `cuInit` with `init_rc`.
    fn fake_driver(name: &str, major: i32, minor: i32, devices: i32, init_rc: i32) -> String {
        let dir = std::env::temp_dir().join(format!("ddpg-fake-cuda-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let src = dir.join(format!("{name}.c"));
        let lib = dir.join(format!("{name}.so"));
        std::fs::write(
            &src,
            format!(
                "int cuInit(unsigned int flags) {{ return flags == 0 ? {init_rc} : 1; }}\n\
                 int cuDeviceGet(int *dev, int ordinal) {{\n\
                   if (ordinal < 0 || ordinal >= {devices}) return 101; *dev = 40 + ordinal; return 0; }}\n\
                 int cuDeviceGetAttribute(int *v, int attr, int dev) {{\n\
                   if (dev < 40 || dev >= 40 + {devices}) return 101;\n\
                   if (attr == 75) {{ *v = {major}; return 0; }}\n\
                   if (attr == 76) {{ *v = {minor}; return 0; }}\n\
                   return 1; }}\n"
            ),
        )
        .unwrap();
        let out = std::process::Command::new("cc")
            .args(["-shared", "-fPIC", "-o"])
            .arg(&lib)
            .arg(&src)
            .output()
            .expect("this test needs a C compiler (`cc`), as building the crate does");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        lib.display().to_string()
    }

    #[test]
    fn compute_capability_is_read_from_the_driver() {
        let turing = fake_driver("turing", 7, 5, 2, 0);
        assert_eq!(compute_capability_via(&turing, 0), Some((7, 5)));
        assert_eq!(compute_capability_via(&turing, 1), Some((7, 5)));
        assert_eq!(compute_capability_via(&turing, 2), None, "no third device");
        let ampere = fake_driver("ampere", 8, 6, 1, 0);
        assert_eq!(compute_capability_via(&ampere, 0), Some((8, 6)));
        // CUDA_ERROR_NO_DEVICE from cuInit: no capability, so `auto` stays in fp32.
        let none = fake_driver("nodevice", 8, 0, 1, 100);
        assert_eq!(compute_capability_via(&none, 0), None);
        assert_eq!(compute_capability_via("/nonexistent/libcuda.so.1", 0), None);
    }

    #[test]
    fn parses_meminfo() {
        let text = "MemTotal:       24000000 kB\nMemAvailable:   1000 kB\n";
        assert_eq!(parse_mem_available(text), Some(1_024_000));
        assert_eq!(parse_mem_available("MemTotal: 5 kB\n"), None);
        assert!(mem_available().is_some_and(|b| b > 0));
    }

    #[test]
    fn this_process_has_memory_and_libraries() {
        assert!(peak_rss_bytes().is_some_and(|b| b > 0));
        assert!(loaded_library_path("libc").is_some());
        assert!(loaded_library_path("no-such-library").is_none());
    }
}

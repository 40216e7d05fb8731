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
        .map(|t| flags_in(&t))
        .unwrap_or_default()
}

/// The flags of the first `flags` line of a /proc/cpuinfo text (after its colon).
pub fn flags_in(cpuinfo: &str) -> Vec<String> {
    cpuinfo
        .lines()
        .find(|l| l.starts_with("flags"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, f)| f.split_whitespace().map(String::from).collect())
        .unwrap_or_default()
}

/// Whether CPU flags include bf16 units: `avx512_bf16` or AMX's `amx_bf16`.
pub fn has_fast_bf16(flags: &[String]) -> bool {
    flags.iter().any(|f| f == "avx512_bf16" || f == "amx_bf16")
}

/// True when /proc/cpuinfo lists `avx512_bf16` or `amx_bf16`.
pub fn cpu_has_fast_bf16() -> bool {
    has_fast_bf16(&cpu_flags())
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

/// How many libtorch threads a process should use on a machine it shares: the cores of its
/// CPU set that other processes left free over the last few seconds.
///
/// libtorch's OpenMP workers spin for a while after each parallel region before they sleep.
/// Alone, that is the fastest way to wait; two processes whose workers spin on the same cores
/// take turns at a crawl (two state runs at 2 threads each on 2 cores: about 8 env steps/s
/// each against 199 alone). One thread per process on its own core does not spin at all. So
/// a run at `threads = 0` polls the CPU time of its cores ([`CoreShare::poll`]) and gives up
/// threads that another process needs, and takes them back when it is gone.
pub struct CoreShare {
    cpus: Vec<usize>,
    max_threads: usize,
    last: CpuTimes,
    at: std::time::Instant,
}

/// Busy clock ticks of some CPUs (all processes) and of this process.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CpuTimes {
    busy: u64,
    own: u64,
}

/// Seconds between two looks at the CPU times.
const SHARE_PERIOD_S: f64 = 2.0;

impl CoreShare {
    /// Polls the cores this process may run on, for at most `max_threads` threads. `None`
    /// where /proc cannot be read (the caller then keeps its thread count).
    pub fn new(max_threads: usize) -> Option<CoreShare> {
        let cpus = allowed_cpus()?;
        let last = cpu_times(&cpus)?;
        Some(CoreShare {
            cpus,
            max_threads: max_threads.max(1),
            last,
            at: std::time::Instant::now(),
        })
    }

    /// The thread count for the next few seconds, once every [`SHARE_PERIOD_S`] (`None` in
    /// between, or when /proc could not be read).
    pub fn poll(&mut self) -> Option<usize> {
        let dt = self.at.elapsed().as_secs_f64();
        if dt < SHARE_PERIOD_S {
            return None;
        }
        let now = cpu_times(&self.cpus)?;
        let n = threads_after(
            self.last,
            now,
            dt * clock_ticks_per_second(),
            self.cpus.len(),
            self.max_threads,
        );
        self.last = now;
        self.at = std::time::Instant::now();
        Some(n)
    }
}

/// The arithmetic of [`CoreShare::poll`]: between two readings `ticks` clock ticks apart, the
/// busy ticks of the `cores` that were not this process's are the other processes' use; the
/// rest of the cores are free, and give [`threads_for_free_cores`].
fn threads_after(
    last: CpuTimes,
    now: CpuTimes,
    ticks: f64,
    cores: usize,
    max_threads: usize,
) -> usize {
    let others =
        now.busy.saturating_sub(last.busy) as f64 - now.own.saturating_sub(last.own) as f64;
    threads_for_free_cores(cores as f64 - (others / ticks).max(0.0), max_threads)
}

/// Threads for `free` cores left by other processes: the whole cores, where a core counts
/// once it is three quarters free, between 1 and `max`.
pub fn threads_for_free_cores(free: f64, max: usize) -> usize {
    ((free + 0.25).floor().max(1.0) as usize).min(max.max(1))
}

fn clock_ticks_per_second() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

/// The CPUs this process may run on (its affinity mask).
fn allowed_cpus() -> Option<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set, and the size passed is its own.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return None;
    }
    let cpus: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect();
    (!cpus.is_empty()).then_some(cpus)
}

fn cpu_times(cpus: &[usize]) -> Option<CpuTimes> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let own = std::fs::read_to_string("/proc/self/stat").ok()?;
    Some(CpuTimes {
        busy: parse_busy_ticks(&stat, cpus)?,
        own: parse_own_ticks(&own)?,
    })
}

/// Busy ticks (user, nice, system, irq, softirq, steal) of the listed CPUs in /proc/stat.
fn parse_busy_ticks(stat: &str, cpus: &[usize]) -> Option<u64> {
    let mut total = 0u64;
    let mut found = 0;
    for line in stat.lines() {
        let mut f = line.split_whitespace();
        let Some(cpu) = f.next().and_then(|n| n.strip_prefix("cpu")) else {
            continue;
        };
        let Ok(id) = cpu.parse::<usize>() else {
            continue;
        };
        if !cpus.contains(&id) {
            continue;
        }
        let v: Vec<u64> = f.filter_map(|x| x.parse().ok()).collect();
        if v.len() < 8 {
            return None;
        }
        // user nice system idle iowait irq softirq steal
        total += v[0] + v[1] + v[2] + v[5] + v[6] + v[7];
        found += 1;
    }
    (found == cpus.len()).then_some(total)
}

/// This process's user + system ticks from /proc/self/stat (fields 14 and 15; the command
/// name before them is in parentheses and may hold spaces).
fn parse_own_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_cores_give_whole_threads_within_bounds() {
        assert_eq!(threads_for_free_cores(2.0, 2), 2);
        assert_eq!(threads_for_free_cores(1.8, 2), 2);
        assert_eq!(threads_for_free_cores(1.6, 2), 1);
        assert_eq!(threads_for_free_cores(1.0, 2), 1);
        assert_eq!(threads_for_free_cores(0.1, 2), 1);
        assert_eq!(threads_for_free_cores(-0.5, 4), 1);
        assert_eq!(threads_for_free_cores(3.9, 2), 2);
        assert_eq!(threads_for_free_cores(3.0, 0), 1);
    }

    /// Excerpts of /proc/cpuinfo from three kinds of machine: a Xeon with AMX, one with
    /// avx512_bf16 only, and an AMD EPYC with AVX2 only.
    #[test]
    fn bf16_units_are_read_from_cpuinfo_flags() {
        let cpu = |flags: &str| {
            format!(
                "processor\t: 0\nvendor_id\t: X\nmodel name\t: M\nflags\t\t: {flags}\n\
                 bugs\t\t: spectre_v1\n\nprocessor\t: 1\nflags\t\t: fpu\n"
            )
        };
        let amx = cpu("fpu sse avx2 avx512f avx512_bf16 amx_bf16 amx_tile amx_int8");
        let bf16 = cpu("fpu sse avx2 avx512f avx512_vnni avx512_bf16");
        let avx2 = cpu("fpu sse fma avx avx2 bmi2");
        assert_eq!(
            flags_in(&avx2),
            ["fpu", "sse", "fma", "avx", "avx2", "bmi2"]
        );
        assert!(has_fast_bf16(&flags_in(&amx)));
        assert!(has_fast_bf16(&flags_in(&bf16)));
        assert!(!has_fast_bf16(&flags_in(&avx2)));
        // Only the first CPU's line counts; a text without flags has none.
        assert!(has_fast_bf16(&flags_in(&format!("{bf16}{avx2}"))));
        assert!(flags_in("model name : avx512_bf16\n").is_empty());
        assert!(!has_fast_bf16(&flags_in("")));
        // A flag that only contains the name is not it.
        assert!(!has_fast_bf16(&flags_in(&cpu("avx512_bf16x amx_bf16_off"))));
    }

    #[test]
    fn proc_stat_lines_parse() {
        let stat = "cpu  10 0 10 100 0 0 0 0 0 0\n\
                    cpu0 1 2 3 100 9 4 5 6 0 0\n\
                    cpu1 10 20 30 100 9 40 50 60 0 0\n\
                    intr 5 6\n";
        assert_eq!(parse_busy_ticks(stat, &[0]), Some(21));
        assert_eq!(parse_busy_ticks(stat, &[0, 1]), Some(21 + 210));
        assert_eq!(parse_busy_ticks(stat, &[2]), None);
        let own = "1234 (ddpg pixels) R 1 2 3 4 5 6 7 8 9 10 77 23 0 0 20 0";
        assert_eq!(parse_own_ticks(own), Some(100));
        assert_eq!(parse_own_ticks("garbage"), None);
    }

    /// The poll's arithmetic on given readings: 200 ticks apart (2 s at 100 ticks/s) on two
    /// cores, this process's own ticks are not counted against it.
    #[test]
    fn other_processes_take_threads_away_and_give_them_back() {
        let at = |busy, own| CpuTimes { busy, own };
        let t0 = at(1000, 500);
        // Alone: both cores busy with this run's own two threads.
        assert_eq!(threads_after(t0, at(1400, 900), 200.0, 2, 2), 2);
        // Another process took one core for the whole interval: one thread.
        assert_eq!(threads_after(t0, at(1400, 700), 200.0, 2, 2), 1);
        // Both cores taken by others: still at least one thread.
        assert_eq!(threads_after(t0, at(1600, 700), 200.0, 2, 2), 1);
        // The other process has gone: the next interval gives the threads back.
        let t1 = at(1400, 700);
        assert_eq!(threads_after(t1, at(1610, 900), 200.0, 2, 2), 2);
        // A little use by others (under a quarter core) does not cost a thread.
        assert_eq!(threads_after(t1, at(1640, 900), 200.0, 2, 2), 2);
        // Never more than the cap, and counters that went backwards count as idle.
        assert_eq!(threads_after(t0, at(1000, 500), 200.0, 8, 4), 4);
        assert_eq!(threads_after(t0, at(900, 400), 200.0, 2, 2), 2);
    }

    /// The poll answers once per period, from /proc (the arithmetic is tested above; that a
    /// busy machine takes threads from a run is tested on the binary, in tests/cli.rs).
    #[test]
    fn this_process_is_polled_once_per_period() {
        let mut s = CoreShare::new(4).expect("/proc readable");
        assert_eq!(s.poll(), None, "no answer before the period");
        s.at -= std::time::Duration::from_secs(3);
        assert!(s.poll().is_some(), "an answer after the period");
        assert_eq!(s.poll(), None, "the period starts again");
    }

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

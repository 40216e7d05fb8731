//! `ddpg-pixels doctor`: what native pieces were found, each with a hint when missing.

use std::fmt::Write as _;

use crate::hw;

/// The libtorch version of the library this process loaded, read from the `version.py` (pip
/// wheel) or `build-version` (libtorch zip) next to the loaded `libtorch_cpu.so`.
pub fn libtorch_version() -> Option<String> {
    // Touch libtorch so it is surely mapped.
    let _ = tch::utils::has_openmp();
    let lib = hw::loaded_library_path("libtorch_cpu.so")?;
    let root = lib.parent()?.parent()?.to_path_buf();
    if let Ok(v) = std::fs::read_to_string(root.join("build-version")) {
        return Some(v.trim().to_string());
    }
    let text = std::fs::read_to_string(root.join("version.py")).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("__version__ = "))
        .map(|v| v.trim().trim_matches('\'').trim_matches('"').to_string())
}

/// The MuJoCo version string reported by the loaded libmujoco.
pub fn mujoco_version() -> String {
    mujoco_rs::mujoco_version().to_string()
}

/// The whole doctor report, as printed by `ddpg-pixels doctor`. Returns the text and whether
/// everything needed for pixel training was found.
pub fn report() -> (String, bool) {
    let mut out = String::new();
    let mut ok = true;
    let _ = writeln!(out, "ddpg-pixels {}", env!("CARGO_PKG_VERSION"));
    match libtorch_version() {
        Some(v) => {
            let _ = writeln!(
                out,
                "libtorch:  {v}  ({})",
                hw::loaded_library_path("libtorch_cpu.so")
                    .map(|p| p.display().to_string())
                    .unwrap_or_default()
            );
        }
        None => {
            ok = false;
            let _ = writeln!(
                out,
                "libtorch:  NOT FOUND  (hint: run scripts/setup-deps, then rebuild)"
            );
        }
    }
    let wait: Vec<String> = ["OMP_WAIT_POLICY", "GOMP_SPINCOUNT"]
        .iter()
        .filter_map(|k| std::env::var(k).ok().map(|v| format!("{k}={v}")))
        .collect();
    let _ = writeln!(
        out,
        "threads:   {} intra-op, OpenMP wait: {}",
        tch::get_num_threads(),
        if wait.is_empty() {
            "libgomp's default".to_string()
        } else {
            wait.join(" ")
        }
    );
    let cuda = tch::Cuda::is_available();
    let _ = writeln!(
        out,
        "CUDA:      {}",
        if cuda {
            let devices: Vec<String> = (0..tch::Cuda::device_count().max(0) as usize)
                .map(|i| match hw::cuda_compute_capability(i) {
                    Some((major, minor)) => format!(
                        "cuda:{i} compute capability {major}.{minor}, precision auto = {}",
                        if hw::capability_has_fast_bf16((major, minor)) {
                            "bf16"
                        } else {
                            "fp32 (bf16 needs 8.0+)"
                        }
                    ),
                    None => format!(
                        "cuda:{i} compute capability unknown (driver did not say), precision auto = fp32"
                    ),
                })
                .collect();
            format!(
                "available, {} device(s): {}",
                devices.len(),
                devices.join("; ")
            )
        } else {
            "not available (CPU only; for a GPU run scripts/setup-deps --cuda on a CUDA machine)"
                .to_string()
        }
    );
    let flags: Vec<String> = hw::cpu_flags()
        .into_iter()
        .filter(|f| {
            ["avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile"].contains(&f.as_str())
        })
        .collect();
    let bf16 = hw::cpu_has_fast_bf16();
    let _ = writeln!(
        out,
        "CPU:       {} ({}); precision auto on cpu = {}",
        hw::cpu_model().unwrap_or_else(|| "unknown".into()),
        if flags.is_empty() {
            "no AVX2/AVX-512 flags seen".to_string()
        } else {
            flags.join(" ")
        },
        if bf16 {
            "bf16 (fast bf16 matmuls detected)"
        } else {
            "fp32 (no avx512_bf16/AMX)"
        }
    );
    let _ = writeln!(
        out,
        "MuJoCo:    {}  ({})",
        mujoco_version(),
        hw::loaded_library_path("libmujoco.so")
            .map(|p| p.display().to_string())
            .unwrap_or_default()
    );
    let mut any_gl = false;
    for (backend, res) in crate::render::probe_backends() {
        match res {
            Ok(renderer) => {
                any_gl = true;
                let _ = writeln!(
                    out,
                    "GL {:<7} ok: context opened and rendered ({renderer})",
                    format!("{backend}:")
                );
            }
            Err(why) => {
                let _ = writeln!(
                    out,
                    "GL {:<7} FAILED: {why}\n           hint: {}",
                    format!("{backend}:"),
                    backend.install_hint()
                );
            }
        }
    }
    if !any_gl {
        ok = false;
        let _ = writeln!(
            out,
            "no GL back end works: pixel observations are unavailable (state runs still work)"
        );
    }
    match crate::render::GlChoice::from_env() {
        Ok(c) => {
            let _ = writeln!(
                out,
                "MUJOCO_GL: {}",
                std::env::var("MUJOCO_GL")
                    .map(|v| format!("{v} ({c:?})"))
                    .unwrap_or_else(|_| "unset (auto: egl, then osmesa)".into())
            );
        }
        Err(e) => {
            let _ = writeln!(out, "MUJOCO_GL: {e}");
            ok = false;
        }
    }
    (out, ok)
}

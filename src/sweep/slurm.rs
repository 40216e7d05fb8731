//! The Slurm job-array script of a sweep.

use std::path::Path;

use super::*;

/// Options of the Slurm script.
#[derive(Debug, Clone)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (the limit of each array task, e.g. `04:00:00`).
    pub time: Option<String>,
    /// `--cpus-per-task`, also each run's libtorch threads.
    pub cpus_per_task: usize,
    /// `--gres` (e.g. `gpu:1`).
    pub gres: Option<String>,
}

/// Whether `t` is a time limit in one of the forms `sbatch --time` takes.
pub(super) fn slurm_time_ok(t: &str) -> bool {
    let nums = |s: &str, most: usize| {
        let parts: Vec<&str> = s.split(':').collect();
        parts.len() <= most
            && parts
                .iter()
                .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
    };
    match t.split_once('-') {
        Some((days, rest)) => nums(days, 1) && nums(rest, 3),
        None => nums(t, 3),
    }
}

/// A bash script for `sbatch`: a job array of one task per run, each running
/// `exe sweep SPEC --index $SLURM_ARRAY_TASK_ID --threads C` (C = `cpus_per_task`). Tasks are
/// requeueable, get SIGTERM two minutes before the time limit (the run saves a checkpoint),
/// and append their output to `OUT/slurm-JOB_TASK.out` (a requeued task's attempts follow each
/// other there; the folder must exist before the job
/// starts). The spec path is made absolute (symlinks resolved when it exists); `exe` is used
/// as given.
pub fn slurm_script(
    spec_path: &Path,
    spec: &SweepSpec,
    runs: &[RunSpec],
    opts: &SlurmOptions,
    exe: &Path,
) -> String {
    let spec_abs = spec_path
        .canonicalize()
        .or_else(|_| std::path::absolute(spec_path))
        .unwrap_or_else(|_| spec_path.to_path_buf());
    let out = std::path::absolute(&spec.out).unwrap_or_else(|_| spec.out.clone());
    let last = runs.len().saturating_sub(1);
    let cpus = opts.cpus_per_task.max(1);
    let mut s = String::from("#!/bin/bash\n#SBATCH --job-name=ddpg-sweep\n");
    s.push_str(&format!("#SBATCH --array=0-{last}\n"));
    s.push_str(&format!("#SBATCH --cpus-per-task={cpus}\n"));
    if let Some(p) = &opts.partition {
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(t) = &opts.time {
        s.push_str(&format!("#SBATCH --time={t}\n"));
    }
    if let Some(g) = &opts.gres {
        s.push_str(&format!("#SBATCH --gres={g}\n"));
    }
    s.push_str("#SBATCH --requeue\n");
    s.push_str("#SBATCH --open-mode=append\n");
    s.push_str(&format!(
        "#SBATCH --output={}/slurm-%A_%a.out\n",
        out.display()
    ));
    s.push_str("#SBATCH --signal=B:TERM@120\n\n");
    s.push_str(&format!(
        "# {} runs of {} into {}, one per array task.\n",
        runs.len(),
        spec_abs.display(),
        out.display()
    ));
    s.push_str(
        "# SIGTERM two minutes before the time limit makes the run save a checkpoint and exit;\n\
         # a requeued or resubmitted task resumes it, and a complete run is skipped.\n",
    );
    s.push_str(&format!(
        "exec {} sweep {} --index $SLURM_ARRAY_TASK_ID --threads {cpus}\n",
        sh_quote(&exe.display().to_string()),
        sh_quote(&spec_abs.display().to_string())
    ));
    s
}

/// A word for the shell: as is when it holds only safe characters, else single-quoted.
pub(super) fn sh_quote(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@%".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

//! The grid: a spec expanded into named runs, and the `train` arguments of each.

use std::collections::HashMap;
use std::path::PathBuf;

use toml::Value;

use crate::env::{ObsMode, make_task};
use crate::train::TrainConfig;

use super::spec::value_arg;
use super::*;

/// One run of a sweep.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunSpec {
    /// Position in the expansion order, from 0 (a Slurm array task's index).
    pub index: usize,
    /// The run's name, unique in the sweep.
    pub name: String,
    /// The run directory: the spec's `out` joined with the name.
    pub dir: PathBuf,
    /// Task name.
    pub task: String,
    /// Observation mode.
    pub obs: ObsMode,
    /// Seed.
    pub seed: u64,
    /// The spec's fixed settings, then this run's axis values, as `key=value`.
    pub sets: Vec<String>,
}

/// A value as it appears in a run name (before the name is sanitised).
pub(super) fn name_part(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Integer(n) => n.to_string(),
        Value::Float(x) => x.to_string(),
        Value::Boolean(b) => b.to_string(),
        Value::Array(items) => items.iter().map(name_part).collect::<Vec<_>>().join("x"),
        other => other.to_string(),
    }
}

pub(super) fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '-'
            }
        })
        .collect()
}

pub(super) fn obs_name(obs: ObsMode) -> &'static str {
    match obs {
        ObsMode::Pixels => "pixels",
        ObsMode::State => "state",
    }
}

/// Expand a spec into its runs, in the order of the module documentation, and check each
/// run's configuration (the preset, then the fixed settings, then the axis values, through
/// [`TrainConfig::with_sets`] and [`TrainConfig::validate`]): an unknown key or a value of the
/// wrong type is a [`SweepError::Input`] naming the key. Two runs of the same name are an error.
pub fn expand(spec: &SweepSpec) -> Result<Vec<RunSpec>, SweepError> {
    for (key, empty) in [
        ("tasks", spec.tasks.is_empty()),
        ("seeds", spec.seeds.is_empty()),
        ("obs", spec.obs.is_empty()),
    ] {
        if empty {
            return Err(input(format!("'{key}' must not be empty")));
        }
    }
    let mut combos: Vec<Vec<(&str, &Value)>> = vec![Vec::new()];
    for (key, values) in &spec.axes {
        if values.is_empty() {
            return Err(input(format!(
                "axes: '{key}' must be a non-empty array of values"
            )));
        }
        let key = key.as_str();
        combos = combos
            .iter()
            .flat_map(|c| {
                values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((key, v));
                    c
                })
            })
            .collect();
    }
    // Per combination of the axes: the name suffix and the `key=value` settings.
    let mut variants: Vec<(String, Vec<String>)> = Vec::with_capacity(combos.len());
    for combo in &combos {
        let mut suffix = String::new();
        let mut sets = Vec::with_capacity(combo.len());
        for &(key, v) in combo {
            let arg = value_arg(v).map_err(|e| input(format!("axes: '{key}': {e}")))?;
            let short = key.rsplit('.').next().unwrap_or(key);
            suffix.push('_');
            suffix.push_str(short);
            suffix.push_str(&name_part(v));
            sets.push(format!("{key}={arg}"));
        }
        variants.push((suffix, sets));
    }
    let mut runs = Vec::new();
    let mut names: HashMap<String, usize> = HashMap::new();
    for task in &spec.tasks {
        for &obs in &spec.obs {
            for (suffix, sets) in &variants {
                for &seed in &spec.seeds {
                    let index = runs.len();
                    let name = sanitize(&format!(
                        "{task}_{}_{}{suffix}_seed{seed}",
                        obs_name(obs),
                        spec.preset
                    ));
                    if let Some(first) = names.insert(name.clone(), index) {
                        return Err(input(format!(
                            "runs {first} and {index} would both be named '{name}': give each \
                             axis distinct values (in names, characters outside A-Za-z0-9._- \
                             become '-')"
                        )));
                    }
                    let mut all = spec.set.clone();
                    all.extend(sets.iter().cloned());
                    runs.push(RunSpec {
                        index,
                        dir: spec.out.join(&name),
                        name,
                        task: task.clone(),
                        obs,
                        seed,
                        sets: all,
                    });
                }
            }
        }
    }
    for task in &spec.tasks {
        make_task(task).map_err(|e| input(format!("tasks: {e}")))?;
        for &obs in &spec.obs {
            let base = TrainConfig::preset(spec.preset, task, obs);
            let fixed = base
                .with_sets(&spec.set)
                .map_err(|e| input(format!("set: {e}")))?;
            for (_, sets) in &variants {
                let mut cfg = fixed
                    .with_sets(sets)
                    .map_err(|e| input(format!("axes: {e}")))?;
                if let Some(s) = spec.steps {
                    cfg.steps = s;
                }
                cfg.validate().map_err(|e| {
                    let with = if sets.is_empty() {
                        String::new()
                    } else {
                        format!(" with {}", sets.join(" "))
                    };
                    input(format!("{task} from {}{with}: {e}", obs_name(obs)))
                })?;
            }
        }
    }
    Ok(runs)
}

/// The arguments (after the program) of `ddpg-pixels train` for a new run: task, `--obs`,
/// `--preset`, `--seed`, `--steps` (when the spec sets it), `--out`, `--set threads=N`, a
/// `--set` per setting, `--force` (a new run's directory holds no checkpoint, only what an
/// unfinished first attempt and the sweep's log left; `train` keeps files it did not write)
/// and `--quiet`.
pub fn train_args(run: &RunSpec, spec: &SweepSpec, threads: usize) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "train".into(),
        run.task.clone(),
        "--obs".into(),
        obs_name(run.obs).into(),
        "--preset".into(),
        spec.preset.to_string(),
        "--seed".into(),
        run.seed.to_string(),
    ];
    if let Some(s) = spec.steps {
        a.push("--steps".into());
        a.push(s.to_string());
    }
    a.push("--out".into());
    a.push(run.dir.display().to_string());
    a.push("--set".into());
    a.push(format!("threads={threads}"));
    for kv in &run.sets {
        a.push("--set".into());
        a.push(kv.clone());
    }
    a.push("--force".into());
    a.push("--quiet".into());
    a
}

/// The arguments of `ddpg-pixels train` that resume a stopped run. A resumed run keeps the
/// settings of its `config.toml`, its threads included.
pub(super) fn resume_args(run: &RunSpec, spec: &SweepSpec) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "train".into(),
        "--resume".into(),
        run.dir.display().to_string(),
    ];
    if let Some(s) = spec.steps {
        a.push("--steps".into());
        a.push(s.to_string());
    }
    a.push("--quiet".into());
    a
}

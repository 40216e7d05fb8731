//! The spec file: its keys, their types, and the parsed [`SweepSpec`].

use std::path::{Path, PathBuf};

use toml::Value;

use crate::agent::Preset;
use crate::env::{ObsMode, task_names};
use crate::train::config::MAX_THREADS;

use super::*;

/// The top-level keys of a spec file.
pub(super) const SPEC_KEYS: &[&str] = &[
    "tasks", "seeds", "obs", "preset", "steps", "out", "threads", "set", "axes",
];

/// A parsed sweep spec (see the module documentation for the file format).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSpec {
    /// Registered task names, in file order.
    pub tasks: Vec<String>,
    /// Seeds, in file order, each once.
    pub seeds: Vec<u64>,
    /// Observation modes, in file order.
    pub obs: Vec<ObsMode>,
    /// The train preset every run starts from.
    pub preset: Preset,
    /// Env steps per run; `None` keeps the preset's (and a resumed run's own).
    pub steps: Option<u64>,
    /// The output root; each run's directory is `out/NAME`.
    pub out: PathBuf,
    /// Swept settings: dotted key and its values, ordered by key.
    pub axes: Vec<(String, Vec<toml::Value>)>,
    /// Settings every run gets, as `key=value`.
    pub set: Vec<String>,
    /// libtorch threads per run; `None`: the available cores shared among the jobs.
    pub threads: Option<usize>,
}

/// Parse a spec file's text. A relative `out` is taken relative to `base_dir` (the spec file's
/// folder). Unknown keys, wrong types, empty arrays, unknown tasks, observation modes or
/// presets, and repeated tasks, seeds or modes are [`SweepError::Input`] naming the key.
/// Setting keys and values are checked against the config by [`expand`].
pub fn parse_spec(text: &str, base_dir: &Path) -> Result<SweepSpec, SweepError> {
    let t: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| input(format!("not valid TOML: {e}")))?;
    if let Some(k) = t.keys().find(|k| !SPEC_KEYS.contains(&k.as_str())) {
        return Err(input(format!(
            "unknown key '{k}'; valid keys: {}",
            SPEC_KEYS.join(", ")
        )));
    }
    let tasks = parse_tasks(&t)?;
    let seeds = parse_seeds(&t)?;
    let obs = parse_obs(&t)?;
    let preset = match t.get("preset") {
        None => Preset::Default,
        Some(Value::String(s)) => s.parse().map_err(|e| input(format!("'preset': {e}")))?,
        Some(v) => return Err(wrong_type("preset", "a string", v)),
    };
    let steps = positive(&t, "steps")?;
    let threads = positive(&t, "threads")?
        .map(|n| {
            usize::try_from(n)
                .ok()
                .filter(|&n| n <= MAX_THREADS)
                .ok_or_else(|| input(format!("'threads' must be at most {MAX_THREADS}, not {n}")))
        })
        .transpose()?;
    let out = match t.get("out") {
        Some(Value::String(s)) if !s.is_empty() => base_dir.join(s),
        Some(Value::String(_)) => return Err(input("'out' must not be empty")),
        Some(v) => return Err(wrong_type("out", "a string (the output folder)", v)),
        None => {
            return Err(input(
                "'out' is required: the folder the runs are written to",
            ));
        }
    };
    let fixed = match t.get("set") {
        None => Vec::new(),
        Some(Value::Table(s)) => leaves("set", s)?,
        Some(v) => return Err(wrong_type("set", "a table of setting = value", v)),
    };
    let mut set = Vec::with_capacity(fixed.len());
    for (key, v) in &fixed {
        check_key("set", key, steps.is_some())?;
        let arg = value_arg(v).map_err(|e| input(format!("set: '{key}': {e}")))?;
        set.push(format!("{key}={arg}"));
    }
    let mut axes = Vec::new();
    match t.get("axes") {
        None => {}
        Some(Value::Table(a)) => {
            for (key, v) in leaves("axes", a)? {
                check_key("axes", &key, steps.is_some())?;
                if fixed.iter().any(|(k, _)| *k == key) {
                    return Err(input(format!("'{key}' is both in 'set' and in 'axes'")));
                }
                let values = match v {
                    Value::Array(vs) if !vs.is_empty() => vs,
                    _ => {
                        return Err(input(format!(
                            "axes: '{key}' must be a non-empty array of values"
                        )));
                    }
                };
                for x in &values {
                    value_arg(x).map_err(|e| input(format!("axes: '{key}': {e}")))?;
                }
                axes.push((key, values));
            }
        }
        Some(v) => return Err(wrong_type("axes", "a table of setting = [values]", v)),
    }
    Ok(SweepSpec {
        tasks,
        seeds,
        obs,
        preset,
        steps,
        out,
        axes,
        set,
        threads,
    })
}

pub(super) fn type_name(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a float",
        Value::Boolean(_) => "a boolean",
        Value::Datetime(_) => "a datetime",
        Value::Array(_) => "an array",
        Value::Table(_) => "a table",
    }
}

pub(super) fn wrong_type(key: &str, want: &str, got: &Value) -> SweepError {
    input(format!("'{key}' must be {want}, not {}", type_name(got)))
}

/// An optional non-empty array.
pub(super) fn array<'a>(t: &'a toml::Table, key: &str) -> Result<Option<&'a [Value]>, SweepError> {
    match t.get(key) {
        None => Ok(None),
        Some(Value::Array(a)) if a.is_empty() => Err(input(format!("'{key}' must not be empty"))),
        Some(Value::Array(a)) => Ok(Some(a.as_slice())),
        Some(v) => Err(wrong_type(key, "an array", v)),
    }
}

pub(super) fn parse_tasks(t: &toml::Table) -> Result<Vec<String>, SweepError> {
    let values =
        array(t, "tasks")?.ok_or_else(|| input("'tasks' is required: an array of task names"))?;
    let known = task_names();
    let mut tasks: Vec<String> = Vec::with_capacity(values.len());
    for v in values {
        let Value::String(s) = v else {
            return Err(input(format!(
                "'tasks' must hold task names (strings), not {}",
                type_name(v)
            )));
        };
        if !known.contains(&s.as_str()) {
            return Err(input(format!(
                "'tasks': unknown task '{s}'; known tasks: {}",
                known.join(", ")
            )));
        }
        if tasks.contains(s) {
            return Err(input(format!("'tasks': '{s}' is listed twice")));
        }
        tasks.push(s.clone());
    }
    Ok(tasks)
}

pub(super) fn parse_seeds(t: &toml::Table) -> Result<Vec<u64>, SweepError> {
    let values = array(t, "seeds")?
        .ok_or_else(|| input("'seeds' is required: an array of seeds (integers)"))?;
    let mut seeds = Vec::with_capacity(values.len());
    for v in values {
        let seed = match v {
            Value::Integer(n) => u64::try_from(*n)
                .map_err(|_| input(format!("'seeds' must be non-negative, not {n}")))?,
            other => {
                return Err(input(format!(
                    "'seeds' must hold integers, not {}",
                    type_name(other)
                )));
            }
        };
        if seeds.contains(&seed) {
            return Err(input(format!("'seeds': {seed} is listed twice")));
        }
        seeds.push(seed);
    }
    Ok(seeds)
}

pub(super) fn parse_obs(t: &toml::Table) -> Result<Vec<ObsMode>, SweepError> {
    let Some(values) = array(t, "obs")? else {
        return Ok(vec![ObsMode::Pixels]);
    };
    let mut modes = Vec::with_capacity(values.len());
    for v in values {
        let Value::String(s) = v else {
            return Err(input(format!(
                "'obs' must hold pixels or state (strings), not {}",
                type_name(v)
            )));
        };
        let mode: ObsMode = s
            .parse()
            .map_err(|e: String| input(format!("'obs': {e}")))?;
        if modes.contains(&mode) {
            return Err(input(format!("'obs': '{s}' is listed twice")));
        }
        modes.push(mode);
    }
    Ok(modes)
}

/// An optional integer of at least 1.
pub(super) fn positive(t: &toml::Table, key: &str) -> Result<Option<u64>, SweepError> {
    match t.get(key) {
        None => Ok(None),
        Some(Value::Integer(n)) if *n >= 1 => u64::try_from(*n)
            .map(Some)
            .map_err(|_| input(format!("'{key}' is out of range: {n}"))),
        Some(Value::Integer(n)) => Err(input(format!("'{key}' must be at least 1, not {n}"))),
        Some(v) => Err(wrong_type(key, "an integer", v)),
    }
}

/// The leaves of a table of settings as (dotted key, value), sorted by key; nested tables
/// are walked, so `agent.batch_size` may be written quoted or as a nested table.
pub(super) fn leaves(section: &str, t: &toml::Table) -> Result<Vec<(String, Value)>, SweepError> {
    fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<(String, Value)>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                Value::Table(sub) => walk(&key, sub, out),
                v => out.push((key, v.clone())),
            }
        }
    }
    let mut out = Vec::new();
    walk("", t, &mut out);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    if let Some(w) = out.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(input(format!("{section}: '{}' is given twice", w[0].0)));
    }
    Ok(out)
}

/// Refuse the settings the sweep sets itself.
pub(super) fn check_key(section: &str, key: &str, top_steps: bool) -> Result<(), SweepError> {
    let owner = match key {
        "seed" => "seeds",
        "threads" => "threads",
        "preset" => "preset",
        "env.task" => "tasks",
        "env.obs" => "obs",
        "steps" if top_steps => "steps",
        _ => return Ok(()),
    };
    Err(input(format!(
        "{section}: '{key}' cannot be set here: the spec's '{owner}' sets it"
    )))
}

/// A value as `--set` takes it: numbers and booleans as written, strings raw, arrays as TOML.
pub(super) fn value_arg(v: &Value) -> Result<String, String> {
    match v {
        Value::String(s) => Ok(s.clone()),
        Value::Integer(n) => Ok(n.to_string()),
        Value::Float(x) => Ok(x.to_string()),
        Value::Boolean(b) => Ok(b.to_string()),
        Value::Array(items) => {
            for x in items {
                value_arg(x)?;
            }
            Ok(v.to_string())
        }
        Value::Datetime(_) => Err("a datetime is not a setting value".into()),
        Value::Table(_) => Err("a table is not a setting value".into()),
    }
}

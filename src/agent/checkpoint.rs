//! Checkpoints: one safetensors file with every flat buffer (online, target, Adam m and v),
//! the Adam step counts, the RNG and noise state, the update counter, and a JSON header
//! (stored as a u8 tensor `__meta__`) that identifies the architecture.
//!
//! Loading validates everything (format tag, observation shape, action size, the layout of
//! every group, each tensor's dtype and shape) before touching the agent, so a foreign,
//! corrupt or mismatched file is an error and never a panic or a half-loaded agent.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use super::noise::AgentRng;
use super::{Agent, AgentConfig, AgentError, Exploration, ObsSpec};

const FORMAT: &str = "ddpg-pixels/agent-checkpoint";
/// 2: conv features flattened in (H, W, C) order (1: (C, H, W); still read, see [`migrate_v1`]).
const VERSION: u32 = 2;

#[derive(Serialize, Deserialize)]
struct Meta {
    format: String,
    version: u32,
    obs: ObsSpec,
    action_dim: usize,
    layouts: Vec<GroupLayout>,
    /// For information (the loading agent keeps its own hyperparameters).
    config: AgentConfig,
}

fn meta_of(agent: &Agent) -> Meta {
    Meta {
        format: FORMAT.into(),
        version: VERSION,
        obs: agent.obs,
        action_dim: agent.action_dim,
        layouts: agent
            .groups()
            .iter()
            .map(|(n, g)| (n.to_string(), g.online.layout()))
            .collect(),
        config: agent.cfg.clone(),
    }
}

/// Name, tensor (live, on the agent's device), expected kind. Empty tensors are skipped.
fn state_tensors(agent: &Agent) -> Vec<(String, Tensor)> {
    let mut v = Vec::new();
    for (name, g) in agent.groups() {
        let mut push = |k: &str, t: &Tensor| {
            if t.numel() > 0 {
                v.push((format!("{name}.{k}"), t.shallow_clone()));
            }
        };
        push("params", &g.online.data);
        push("buffers", &g.online.buf);
        push("target.params", &g.target.data);
        push("target.buffers", &g.target.buf);
        push("adam.m", &g.adam.m);
        push("adam.v", &g.adam.v);
    }
    v
}

fn err(path: &Path, msg: impl Into<String>) -> AgentError {
    AgentError::Checkpoint {
        path: path.display().to_string(),
        msg: msg.into(),
    }
}

/// Writes `path` atomically ([`crate::atomic::write_with`]): `write` fills a temporary file
/// in the same directory, which is then renamed over `path`, so a crash leaves the old file.
pub(crate) fn write_via_temp(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), String>,
) -> Result<(), AgentError> {
    crate::atomic::write_with(path, |tmp| write(tmp).map_err(std::io::Error::other))
        .map_err(|e| err(path, format!("write failed: {e}")))
}

/// Writes `tensors` to `path` atomically (see [`write_via_temp`]).
fn write_atomic(tensors: &[(String, Tensor)], path: &Path) -> Result<(), AgentError> {
    let cpu: Vec<(String, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (n.clone(), t.detach().to_device(Device::Cpu).contiguous()))
        .collect();
    write_via_temp(path, |tmp| {
        Tensor::write_safetensors(&cpu, tmp).map_err(|e| e.to_string())
    })
}

/// See [`Agent::save`].
pub fn save(agent: &Agent, path: &Path) -> Result<(), AgentError> {
    let meta = serde_json::to_vec(&meta_of(agent)).map_err(|e| err(path, e.to_string()))?;
    let mut t = state_tensors(agent);
    t.push(("__meta__".into(), Tensor::from_slice(&meta)));
    let rng: Vec<i64> = agent.rng.state().iter().map(|&x| x as i64).collect();
    t.push(("rng".into(), Tensor::from_slice(&rng)));
    t.push(("ou".into(), Tensor::from_slice(&agent.ou.x)));
    if agent.cfg.exploration == Exploration::Colored {
        // No sequence before the first exploring step: then only the position is written.
        let (seq, pos) = agent.colored.state();
        if !seq.is_empty() {
            t.push(("colored".into(), Tensor::from_slice(seq)));
        }
        t.push(("colored_pos".into(), Tensor::from_slice(&[pos as i64])));
    }
    let mut counters = vec![agent.updates as i64];
    counters.extend(agent.groups().iter().map(|(_, g)| g.adam.step));
    t.push(("counters".into(), Tensor::from_slice(&counters)));
    write_atomic(&t, path)
}

fn take(
    path: &Path,
    map: &mut HashMap<String, Tensor>,
    name: &str,
    kind: Kind,
    shape: &[i64],
) -> Result<Tensor, AgentError> {
    let t = map
        .remove(name)
        .ok_or_else(|| err(path, format!("missing tensor {name:?}")))?;
    if t.kind() != kind || t.size() != shape {
        return Err(err(
            path,
            format!(
                "tensor {name:?} is {:?} {:?}, expected {kind:?} {shape:?}",
                t.kind(),
                t.size()
            ),
        ));
    }
    Ok(t)
}

/// A group's name and its `(entry name, shape)` list.
type GroupLayout = (String, Vec<(String, Vec<i64>)>);
type Layouts = [GroupLayout];

/// A readable description of the first difference between two layouts.
fn layout_diff(file: &Layouts, mine: &Layouts) -> String {
    let hint = "was it saved with other network options?";
    let gn = |l: &Layouts| {
        l.iter()
            .map(|(n, _)| n.clone())
            .collect::<Vec<_>>()
            .join(", ")
    };
    if file.len() != mine.len() || file.iter().zip(mine).any(|(a, b)| a.0 != b.0) {
        return format!(
            "network groups differ (file: {}; agent: {}); {hint}",
            gn(file),
            gn(mine)
        );
    }
    for ((g, fe), (_, me)) in file.iter().zip(mine) {
        for i in 0..fe.len().max(me.len()) {
            let (a, b) = (fe.get(i), me.get(i));
            if a != b {
                let show = |e: Option<&(String, Vec<i64>)>| {
                    e.map(|(n, s)| format!("{n} {s:?}"))
                        .unwrap_or_else(|| "nothing".into())
                };
                return format!("{g}: file has {}, agent has {}; {hint}", show(a), show(b));
            }
        }
    }
    format!("network layout differs; {hint}")
}

/// See [`Agent::load`].
pub fn load(agent: &mut Agent, path: &Path) -> Result<(), AgentError> {
    if !path.is_file() {
        return Err(err(path, "no such file"));
    }
    let list = Tensor::read_safetensors(path)
        .map_err(|e| err(path, format!("not a readable safetensors file: {e}")))?;
    let mut map: HashMap<String, Tensor> = list.into_iter().collect();

    let m = map
        .remove("__meta__")
        .ok_or_else(|| err(path, "no __meta__: not an agent checkpoint"))?;
    if m.kind() != Kind::Uint8 || m.dim() != 1 {
        return Err(err(
            path,
            "__meta__ is not a u8 vector: not an agent checkpoint",
        ));
    }
    let bytes: Vec<u8> = Vec::try_from(&m)?;
    let meta: Meta =
        serde_json::from_slice(&bytes).map_err(|e| err(path, format!("unreadable header: {e}")))?;
    if meta.format != FORMAT || !(1..=VERSION).contains(&meta.version) {
        return Err(err(
            path,
            format!(
                "format {} v{}, expected {FORMAT} v1 to v{VERSION}",
                meta.format, meta.version
            ),
        ));
    }
    let mine = meta_of(agent);
    if meta.obs != mine.obs || meta.action_dim != mine.action_dim {
        return Err(err(
            path,
            format!(
                "written for obs {:?} / {} action dims, this agent has {:?} / {}",
                meta.obs, meta.action_dim, mine.obs, mine.action_dim
            ),
        ));
    }
    if meta.layouts != mine.layouts {
        return Err(err(path, layout_diff(&meta.layouts, &mine.layouts)));
    }

    // Validate every tensor before writing any.
    let mut pairs = Vec::new();
    for (name, live) in state_tensors(agent) {
        let t = take(path, &mut map, &name, live.kind(), &live.size())?;
        pairs.push((name, live, t));
    }
    let rng = take(path, &mut map, "rng", Kind::Int64, &[4])?;
    let ou = take(
        path,
        &mut map,
        "ou",
        Kind::Double,
        &[agent.action_dim as i64],
    )?;
    // The colored noise's sequences (none before the first exploring step) and position.
    let colored = if agent.cfg.exploration == Exploration::Colored {
        let seq = match map.get("colored").map(|t| t.numel() as i64) {
            Some(n) => Vec::<f64>::try_from(&take(path, &mut map, "colored", Kind::Double, &[n])?)?,
            None => Vec::new(),
        };
        let pos = take(path, &mut map, "colored_pos", Kind::Int64, &[1])?;
        let pos = usize::try_from(Vec::<i64>::try_from(&pos)?[0])
            .map_err(|_| err(path, "negative colored noise position"))?;
        let mut colored = agent.colored.clone();
        colored.restore(seq, pos).map_err(|e| err(path, e))?;
        Some(colored)
    } else {
        None
    };
    let ng = agent.groups().len() as i64;
    let counters = take(path, &mut map, "counters", Kind::Int64, &[1 + ng])?;
    if let Some(extra) = map.keys().next() {
        return Err(err(path, format!("unexpected tensor {extra:?}")));
    }
    let rng: Vec<i64> = Vec::try_from(&rng)?;
    let rng = AgentRng::from_state([rng[0] as u64, rng[1] as u64, rng[2] as u64, rng[3] as u64])
        .ok_or_else(|| err(path, "invalid RNG state"))?;
    let ou: Vec<f64> = Vec::try_from(&ou)?;
    let counters: Vec<i64> = Vec::try_from(&counters)?;
    if counters.iter().any(|&c| c < 0) {
        return Err(err(path, "negative counters"));
    }

    if meta.version == 1 {
        migrate_v1(agent, &mut pairs);
    }
    tch::no_grad(|| {
        for (_, mut live, t) in pairs {
            live.copy_(&t);
        }
    });
    agent.rng = rng;
    agent.ou.x = ou;
    if let Some(colored) = colored {
        agent.colored = colored;
    }
    agent.updates = counters[0] as u64;
    for ((_, g), &c) in agent.groups_mut().into_iter().zip(&counters[1..]) {
        g.adam.step = c;
    }
    Ok(())
}

/// Format 1 flattened the conv features in (C, H, W) order, format 2 in (H, W, C) (a free view
/// of channels-last activations). Reorders the feature columns of every weight that reads
/// them, in the loaded parameters, targets and both Adam moments (all elementwise-aligned
/// with the parameters), so that the agent computes exactly the same function as before.
fn migrate_v1(agent: &Agent, pairs: &mut [(String, Tensor, Tensor)]) {
    let Some([c, h, w]) = agent.encoder.conv_out_shape() else {
        return;
    };
    let n = c * h * w;
    let groups = agent.groups();
    tch::no_grad(|| {
        for (group, idx) in agent.conv_reading_weights() {
            let Some((_, g)) = groups.iter().find(|(name, _)| *name == group) else {
                continue;
            };
            let e = &g.online.entries[idx];
            let out = e.shape[0];
            for suffix in ["params", "target.params", "adam.m", "adam.v"] {
                let key = format!("{group}.{suffix}");
                if let Some((_, _, t)) = pairs.iter_mut().find(|(k, _, _)| *k == key) {
                    let mut cols = t
                        .narrow(0, e.offset, e.numel())
                        .view(e.shape.as_slice())
                        .narrow(1, 0, n);
                    let hwc = cols
                        .reshape([out, c, h, w])
                        .permute([0, 2, 3, 1])
                        .reshape([out, n]);
                    cols.copy_(&hwc);
                }
            }
        }
    });
}

//! The policy file, `policy.safetensors`: the weights the policy reads (its encoder, named
//! `encoder.*`, and the actor, `actor.*`, in fp32), for use outside this program, with a JSON
//! description under the safetensors metadata key [`METADATA_KEY`] that says how to run it:
//! the input (layout, dtype, frame order), the preprocessing, every layer of the encoder and
//! the actor, the action bounds, the env settings the policy was trained with, and the whole
//! agent configuration (from which [`agent_from_file`] rebuilds the policy).
//!
//! Files from older runs have no metadata; [`load_weights`] still loads their tensors into an
//! agent built from the run's config.toml.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::json;
use tch::{Device, Kind, Tensor};

use super::config::PixelRange;
use super::{Agent, AgentConfig, AgentError, ObsSpec};
use crate::render::RenderLook;

/// The metadata key holding the JSON description.
pub const METADATA_KEY: &str = "ddpg_pixels";
/// The description's format tag.
pub const FORMAT: &str = "ddpg-pixels/policy";
/// The description's version.
pub const VERSION: u32 = 1;
/// LayerNorm epsilon of the trunks.
const LN_EPS: f64 = 1e-5;
/// Batch-norm epsilon.
const BN_EPS: f64 = 1e-5;

/// The environment settings a policy expects (what the agent itself does not know).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvInfo {
    /// Task name.
    pub task: String,
    /// Env steps per action (the action is held, the rewards summed); each env step is the
    /// task's own control step of one or more physics steps.
    pub action_repeat: usize,
    /// Frames stacked along the channel axis (pixels).
    pub frame_stack: usize,
    /// Square image side (pixels).
    pub image_size: usize,
    /// Camera the frames come from (pixels).
    pub camera: String,
    /// One frame per repeat instead of one per action (the DDPG paper's input).
    pub render_every_repeat: bool,
    /// Action bounds per dimension: the policy outputs [-1, 1], mapped as is.
    pub action_low: Vec<f32>,
    /// Upper bounds.
    pub action_high: Vec<f32>,
    /// The look the frames were rendered in, `cheap` or `dmc` (pixels; absent in older files
    /// and for state).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub look: Option<RenderLook>,
}

impl EnvInfo {
    /// The settings of `env` that a policy acting in it expects.
    pub fn of(env: &crate::env::Env) -> EnvInfo {
        let e = env.config();
        let a = env.action_spec();
        EnvInfo {
            task: e.task.clone(),
            action_repeat: e.action_repeat,
            frame_stack: e.frame_stack,
            image_size: e.image_size,
            camera: env.task().camera().to_string(),
            render_every_repeat: e.render_every_repeat,
            action_low: a.low.clone(),
            action_high: a.high.clone(),
            look: env.look(),
        }
    }
}

/// Keys of a description that explain rather than define: wording may change between
/// versions without changing how the policy runs.
const PROSE_KEYS: [&str; 6] = ["layout", "flatten", "input", "range", "formula", "applies"];

/// Where description `built` (of an agent and env built from a run's settings) departs from
/// `saved` (a policy file's): one `(key, saved value, built value)` per difference, over the
/// keys `saved` holds (older files hold fewer; one saved without env settings has none).
/// Compared is what decides how the policy acts: the observation, preprocessing, layers,
/// action size and env settings; not the agent's training hyperparameters (`agent_config`)
/// nor the prose keys.
pub fn description_differences(
    saved: &serde_json::Value,
    built: &serde_json::Value,
) -> Vec<(String, String, String)> {
    fn walk(
        path: &str,
        saved: &serde_json::Value,
        built: Option<&serde_json::Value>,
        out: &mut Vec<(String, String, String)>,
    ) {
        use serde_json::Value;
        match (saved, built) {
            (Value::Object(s), Some(Value::Object(b))) => {
                let top = path.is_empty();
                for (k, v) in s {
                    // A file saved without env settings has `env: null`: nothing recorded.
                    if (top && ["agent_config", "format", "version"].contains(&k.as_str()))
                        || (top && k == "env" && v.is_null())
                        || (v.is_string() && PROSE_KEYS.contains(&k.as_str()))
                    {
                        continue;
                    }
                    let p = if top {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    walk(&p, v, b.get(k), out);
                }
            }
            (Value::Array(s), Some(Value::Array(b))) if s.len() == b.len() => {
                for (i, (x, y)) in s.iter().zip(b).enumerate() {
                    walk(&format!("{path}[{i}]"), x, Some(y), out);
                }
            }
            (s, Some(b)) if s == b => {}
            (s, b) => out.push((
                path.to_string(),
                s.to_string(),
                b.map_or("missing".to_string(), |b| b.to_string()),
            )),
        }
    }
    let mut out = Vec::new();
    walk("", saved, Some(built), &mut out);
    out
}

fn err(path: &Path, msg: impl Into<String>) -> AgentError {
    AgentError::Checkpoint {
        path: path.display().to_string(),
        msg: msg.into(),
    }
}

/// A batch-norm layer's tensors (evaluation mode: the running statistics normalise).
fn bn_json(prefix: &str) -> serde_json::Value {
    json!({
        "weight": format!("{prefix}.weight"), "bias": format!("{prefix}.bias"),
        "running_mean": format!("{prefix}.running_mean"), "running_var": format!("{prefix}.running_var"),
        "eps": BN_EPS, "applies": "after the layer's product, before its activation",
    })
}

fn trunk_json(in_dim: i64, out: usize, prefix: &str) -> serde_json::Value {
    json!({
        "linear": {"weight": format!("{prefix}trunk.linear.weight"), "bias": format!("{prefix}trunk.linear.bias"), "in": in_dim, "out": out},
        "layer_norm": {"weight": format!("{prefix}trunk.ln.weight"), "bias": format!("{prefix}trunk.ln.bias"), "eps": LN_EPS},
        "activation": "tanh",
    })
}

/// The JSON description of `agent`'s policy (see the module documentation).
pub fn describe(agent: &Agent, env: Option<&EnvInfo>) -> serde_json::Value {
    let cfg = &agent.cfg;
    let enc = &agent.encoder;
    let observation = match agent.obs {
        ObsSpec::Pixels {
            channels,
            height,
            width,
        } => json!({
            "kind": "pixels",
            "dtype": "uint8",
            "shape": [channels, height, width],
            "layout": "C x H x W; frames stacked along C, oldest first, RGB within each frame",
        }),
        ObsSpec::State { dim } => json!({"kind": "state", "dtype": "float32", "shape": [dim]}),
    };
    let encoder = match agent.obs {
        ObsSpec::Pixels { channels, .. } => {
            let mut c = channels;
            let convs: Vec<_> = cfg
                .conv_strides
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    let l = json!({
                        "weight": format!("encoder.conv{i}.weight"), "bias": format!("encoder.conv{i}.bias"),
                        "in": c, "out": cfg.conv_filters, "kernel": cfg.conv_kernel, "stride": s,
                        "padding": 0, "activation": "relu",
                        "batch_norm": cfg.batch_norm.then(|| bn_json(&format!("encoder.conv{i}.bn"))),
                    });
                    c = cfg.conv_filters;
                    l
                })
                .collect();
            json!({
                "convs": convs,
                "flatten": "(H, W, C) order: x.permute(0, 2, 3, 1).flatten(1) in PyTorch",
                "conv_features": enc.conv_dim(),
                "trunk": (cfg.trunk_dim > 0).then(|| trunk_json(enc.conv_dim(), cfg.trunk_dim, "encoder.")),
            })
        }
        ObsSpec::State { dim } => {
            let mut d = dim as i64;
            let hidden: Vec<_> = cfg
                .state_encoder_widths()
                .iter()
                .enumerate()
                .map(|(i, &h)| {
                    let l = json!({
                        "weight": format!("encoder.hidden{i}.weight"),
                        "bias": format!("encoder.hidden{i}.bias"),
                        "in": d, "out": h, "activation": "elu",
                    });
                    d = h as i64;
                    l
                })
                .collect();
            json!({
                "batch_norm_input": cfg.batch_norm.then(|| bn_json("encoder.bn_in")),
                "hidden": hidden,
                "trunk": (cfg.state_trunk_width() > 0)
                    .then(|| trunk_json(d, cfg.state_trunk_width(), "encoder.")),
                "concat_state": cfg.state_features_concat(),
                "out": enc.out_dim(),
            })
        }
    };
    let actor_input = if agent.actor_trunk {
        "the encoder's conv features (flattened), through the actor's own trunk"
    } else if agent.obs.is_pixels() && cfg.trunk_dim > 0 {
        "the encoder's trunk output"
    } else if agent.obs.is_pixels() {
        "the encoder's conv features (flattened)"
    } else if cfg.state_features_concat() {
        "the encoder's trunk output, then the state vector (the encoder's features)"
    } else if !cfg.state_encoder_widths().is_empty() {
        "the encoder's trunk output over its ELU layers over the state vector"
    } else if cfg.state_trunk_width() > 0 {
        "the encoder's trunk output over the state vector"
    } else {
        "the state vector"
    };
    let mut d = if agent.actor_trunk {
        cfg.trunk_dim as i64
    } else {
        enc.out_dim()
    };
    let hidden: Vec<_> = cfg
        .hidden
        .iter()
        .enumerate()
        .map(|(i, &h)| {
            let l = json!({
                "weight": format!("actor.fc{i}.weight"), "bias": format!("actor.fc{i}.bias"),
                "in": d, "out": h, "activation": "relu",
                "batch_norm": cfg.batch_norm.then(|| bn_json(&format!("actor.fc{i}.bn"))),
            });
            d = h as i64;
            l
        })
        .collect();
    let actor = json!({
        "input": actor_input,
        "trunk": agent.actor_trunk.then(|| trunk_json(enc.conv_dim(), cfg.trunk_dim, "actor.")),
        "hidden": hidden,
        "output": {"weight": "actor.out.weight", "bias": "actor.out.bias", "in": d, "out": agent.action_dim, "activation": "tanh"},
    });
    let preprocessing = match (agent.obs, cfg.pixel_range) {
        (ObsSpec::State { .. }, _) => json!({"formula": "none: the state vector as float32"}),
        (_, PixelRange::Centered) => json!({"pixel_range": "centered", "formula": "x / 255 - 0.5"}),
        (_, PixelRange::ZeroOne) => json!({"pixel_range": "zero_one", "formula": "x / 255"}),
    };
    json!({
        "format": FORMAT,
        "version": VERSION,
        "observation": observation,
        "preprocessing": preprocessing,
        "architecture": {"encoder": encoder, "actor": actor, "batch_norm": cfg.batch_norm},
        "action": {"dim": agent.action_dim, "range": "tanh output in [-1, 1]; the env clips to its bounds"},
        "env": env,
        "agent_config": cfg,
    })
}

/// Writes the policy's tensors and its description to `path` (atomically: a temporary file in
/// the same directory, then a rename).
pub fn save(agent: &Agent, path: &Path, env: Option<&EnvInfo>) -> Result<(), AgentError> {
    let enc = agent
        .actor_encoder_params
        .as_ref()
        .unwrap_or(&agent.encoder_params);
    let mut tensors = enc.online.named_tensors("encoder.");
    tensors.extend(agent.actor_params.online.named_tensors("actor."));
    let mut bytes: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(tensors.len());
    for (name, t) in tensors {
        let t = t.to_kind(Kind::Float).contiguous();
        let shape: Vec<usize> = t.size().iter().map(|&s| s as usize).collect();
        let v: Vec<f32> = Vec::try_from(t.view([-1]))?;
        bytes.push((
            name,
            shape,
            v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        ));
    }
    let views = bytes
        .iter()
        .map(|(n, s, b)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                .map(|v| (n.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| err(path, format!("{e:?}")))?;
    let meta = HashMap::from([(METADATA_KEY.to_string(), describe(agent, env).to_string())]);
    super::checkpoint::write_via_temp(path, |tmp| {
        safetensors::serialize_to_file(views, &Some(meta), tmp).map_err(|e| format!("{e:?}"))
    })
}

/// The description in a policy file; `None` for a file without one (older runs).
pub fn read_metadata(path: &Path) -> Result<Option<serde_json::Value>, AgentError> {
    let buf = std::fs::read(path).map_err(|e| err(path, e.to_string()))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&buf)
        .map_err(|e| err(path, format!("not a readable safetensors file: {e:?}")))?;
    let Some(text) = meta.metadata().as_ref().and_then(|m| m.get(METADATA_KEY)) else {
        return Ok(None);
    };
    let v: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| err(path, format!("unreadable {METADATA_KEY} metadata: {e}")))?;
    if v["format"] != FORMAT || v["version"].as_u64().is_none_or(|n| n > VERSION as u64) {
        return Err(err(
            path,
            format!(
                "policy metadata is {} v{}, expected {FORMAT} v1 to v{VERSION}",
                v["format"], v["version"]
            ),
        ));
    }
    Ok(Some(v))
}

/// Loads a policy file's tensors into `agent`'s policy (the encoder it acts with and the
/// actor). Every tensor of the policy must be there with its shape; nothing is changed
/// otherwise.
pub fn load_weights(agent: &mut Agent, path: &Path) -> Result<(), AgentError> {
    let list = Tensor::read_safetensors(path)
        .map_err(|e| err(path, format!("not a readable safetensors file: {e}")))?;
    let map: HashMap<String, Tensor> = list.into_iter().collect();
    let mut pending = Vec::new();
    {
        let enc = agent
            .actor_encoder_params
            .as_ref()
            .unwrap_or(&agent.encoder_params);
        for (prefix, set) in [
            ("encoder.", &enc.online),
            ("actor.", &agent.actor_params.online),
        ] {
            let entries = set.entries.iter().zip(&set.views);
            let bufs = set.buf_entries.iter().zip(&set.buf_views);
            for (e, view) in entries.chain(bufs) {
                let name = format!("{prefix}{}", e.name);
                let t = map
                    .get(&name)
                    .ok_or_else(|| err(path, format!("missing tensor {name:?}")))?;
                if t.size() != e.shape || t.kind() != Kind::Float {
                    return Err(err(
                        path,
                        format!(
                            "tensor {name:?} is {:?} {:?}, the policy needs Float {:?}",
                            t.kind(),
                            t.size(),
                            e.shape
                        ),
                    ));
                }
                pending.push((view.shallow_clone(), t.shallow_clone()));
            }
        }
    }
    tch::no_grad(|| {
        for (mut dst, src) in pending {
            let src = src.to_device(dst.device());
            dst.copy_(&src);
        }
    });
    Ok(())
}

/// Builds an agent from a policy file alone: the description's agent config, observation and
/// action size, then the tensors. Only the policy is meaningful (critic and targets keep their
/// initial values). Errors for a file without a description.
pub fn agent_from_file(
    path: &Path,
    device: Device,
) -> Result<(Agent, serde_json::Value), AgentError> {
    let meta = read_metadata(path)?.ok_or_else(|| {
        err(
            path,
            "no ddpg_pixels metadata (a policy file from an older run): load it with its run's config.toml",
        )
    })?;
    let cfg: AgentConfig = serde_json::from_value(meta["agent_config"].clone())
        .map_err(|e| err(path, format!("agent_config: {e}")))?;
    let shape: Vec<usize> = serde_json::from_value(meta["observation"]["shape"].clone())
        .map_err(|e| err(path, format!("observation shape: {e}")))?;
    let obs = match (meta["observation"]["kind"].as_str(), shape.as_slice()) {
        (Some("pixels"), &[channels, height, width]) => ObsSpec::Pixels {
            channels,
            height,
            width,
        },
        (Some("state"), &[dim]) => ObsSpec::State { dim },
        _ => {
            return Err(err(
                path,
                "observation: expected pixels [C, H, W] or state [D]",
            ));
        }
    };
    let action_dim = meta["action"]["dim"]
        .as_u64()
        .ok_or_else(|| err(path, "action.dim missing"))? as usize;
    let mut agent = Agent::new(&cfg, obs, action_dim, device, 0)?;
    load_weights(&mut agent, path)?;
    Ok((agent, meta))
}

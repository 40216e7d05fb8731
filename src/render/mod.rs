//! Off-screen rendering of MuJoCo scenes with no display: EGL (through mujoco-rs's renderer,
//! on Mesa's llvmpipe or a GPU driver) or OSMesa (our own small back end over libOSMesa and
//! MuJoCo's `mjr_*` calls).
//!
//! A renderer holds a GL context that is current on the thread that made it: it is not `Send`.
//! Each environment owns its renderer and lives on one thread.

mod egl;
mod osmesa;

use std::fmt;
use std::str::FromStr;

use mujoco_rs::prelude::*;

pub use egl::EglRenderer;
pub use osmesa::OsmesaRenderer;

/// The physics type every environment uses: MuJoCo data owning its model.
pub type Physics = MjData<Box<MjModel>>;

/// An OpenGL back end for off-screen rendering.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GlBackend {
    /// EGL device platform (Mesa llvmpipe on a CPU machine, the vendor driver on a GPU).
    Egl,
    /// Mesa's OSMesa software renderer (libOSMesa).
    Osmesa,
}

impl GlBackend {
    /// All back ends, in the order `auto` tries them.
    pub const ALL: [GlBackend; 2] = [GlBackend::Egl, GlBackend::Osmesa];

    /// The lower-case name used by `MUJOCO_GL` and `--gl`.
    pub fn name(self) -> &'static str {
        match self {
            GlBackend::Egl => "egl",
            GlBackend::Osmesa => "osmesa",
        }
    }

    /// What to install when this back end cannot open a context.
    pub fn install_hint(self) -> &'static str {
        match self {
            GlBackend::Egl => {
                "install libegl1 libegl-mesa0 libgl1-mesa-dri (Debian) or a GPU driver with EGL"
            }
            GlBackend::Osmesa => "install libosmesa6 (Debian)",
        }
    }
}

impl fmt::Display for GlBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Which back end to use: one named, or `auto` (EGL, then OSMesa).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GlChoice {
    /// Try EGL, then OSMesa.
    #[default]
    Auto,
    /// EGL only.
    Egl,
    /// OSMesa only.
    Osmesa,
}

impl GlChoice {
    /// The back ends to try, in order.
    pub fn candidates(self) -> &'static [GlBackend] {
        match self {
            GlChoice::Auto => &GlBackend::ALL,
            GlChoice::Egl => &[GlBackend::Egl],
            GlChoice::Osmesa => &[GlBackend::Osmesa],
        }
    }

    /// The choice from the `MUJOCO_GL` environment variable, as dm_control reads it
    /// (`egl`, `osmesa`; unset or empty means auto).
    pub fn from_env() -> Result<GlChoice, RenderError> {
        match std::env::var("MUJOCO_GL") {
            Ok(v) if !v.trim().is_empty() => v.parse().map_err(|_| RenderError::BadChoice {
                value: v,
                source_name: "MUJOCO_GL",
            }),
            _ => Ok(GlChoice::Auto),
        }
    }

    /// `--gl` when given, else `MUJOCO_GL`, else auto.
    pub fn resolve(flag: Option<GlChoice>) -> Result<GlChoice, RenderError> {
        match flag {
            Some(c) => Ok(c),
            None => GlChoice::from_env(),
        }
    }
}

impl FromStr for GlChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(GlChoice::Auto),
            "egl" => Ok(GlChoice::Egl),
            "osmesa" => Ok(GlChoice::Osmesa),
            other => Err(format!(
                "unknown GL back end '{other}' (expected auto, egl or osmesa)"
            )),
        }
    }
}

/// Render quality: the DMC look (2048 shadow map, 4x multisampling) or the cheap look for
/// software renderers (no shadows, no multisampling).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RenderLook {
    /// Cheap on a software renderer (llvmpipe, OSMesa), DMC on a hardware one.
    #[default]
    Auto,
    /// shadowsize 0, offsamples 0.
    Cheap,
    /// The DeepMind Control Suite look: shadowsize 2048, offsamples 4.
    Dmc,
}

impl FromStr for RenderLook {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(RenderLook::Auto),
            "cheap" => Ok(RenderLook::Cheap),
            "dmc" => Ok(RenderLook::Dmc),
            other => Err(format!(
                "unknown render look '{other}' (expected auto, cheap or dmc)"
            )),
        }
    }
}

/// The largest image side a renderer accepts.
pub const MAX_RENDER_SIZE: usize = 4096;

/// Errors of the render module.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No back end could open a context; lists each one tried with its reason.
    #[error("{}", no_gl_message(.tried))]
    NoBackend {
        /// (back end, why it failed: the whole source chain).
        tried: Vec<(GlBackend, String)>,
    },
    /// A bad `MUJOCO_GL` value.
    #[error(
        "{source_name}='{value}' is not a GL back end (expected egl or osmesa, or unset for auto)"
    )]
    BadChoice {
        /// The value given.
        value: String,
        /// Where it came from.
        source_name: &'static str,
    },
    /// The camera name is not in the model.
    #[error("camera '{0}' is not in the model")]
    NoCamera(String),
    /// The requested size is zero or too large.
    #[error("render size {width}x{height} is not within 1..={offwidth} x 1..={offheight}")]
    TooLarge {
        /// Requested width.
        width: usize,
        /// Requested height.
        height: usize,
        /// Model's offwidth.
        offwidth: usize,
        /// Model's offheight.
        offheight: usize,
    },
    /// Rendering failed after the context was made.
    #[error("rendering failed ({backend}): {reason}")]
    Failed {
        /// The back end.
        backend: GlBackend,
        /// The reason, with its source chain.
        reason: String,
    },
}

fn no_gl_message(tried: &[(GlBackend, String)]) -> String {
    let mut s = String::from("no OpenGL back end could open an off-screen context. Tried:");
    for (b, why) in tried {
        s.push_str(&format!("\n  - {b}: {why}\n    fix: {}", b.install_hint()));
    }
    s.push_str("\n(scripts/setup-deps installs both; `ddpg-pixels doctor` shows what is found; state-only runs need no GL: --obs state)");
    s
}

/// An error and all its sources, joined with ": " (mujoco-rs's GL errors say only
/// "glutin operation failed" at the top).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(src) = cur {
        let t = src.to_string();
        if !s.ends_with(&t) {
            s.push_str(": ");
            s.push_str(&t);
        }
        cur = src.source();
    }
    s
}

/// What `look` renders as on a back end: `Cheap` or `Dmc`, never `Auto` (which picks by the back
/// end).
pub fn resolve_look(look: RenderLook, backend: GlBackend) -> RenderLook {
    match look {
        RenderLook::Auto => {
            // Both back ends run on Mesa's software rasteriser on a CPU machine; on an NVIDIA
            // EGL device the DMC look is affordable, and auto keeps the cheap look for llvmpipe.
            if backend == GlBackend::Osmesa || !egl::hardware_egl_likely() {
                RenderLook::Cheap
            } else {
                RenderLook::Dmc
            }
        }
        q => q,
    }
}

/// Apply a render look to the model's visual settings, before any context is made.
pub fn apply_look(physics: &mut Physics, look: RenderLook, backend: GlBackend) {
    let cheap = resolve_look(look, backend) == RenderLook::Cheap;
    let q = &mut physics.model_vis_mut().quality;
    if cheap {
        q.shadowsize = 0;
        q.offsamples = 0;
    } else {
        q.shadowsize = 2048;
        q.offsamples = 4;
    }
}

/// An off-screen renderer of one camera at one size, on one back end.
pub enum Renderer {
    /// EGL through mujoco-rs.
    Egl(EglRenderer),
    /// OSMesa through our own back end.
    Osmesa(OsmesaRenderer),
}

impl Renderer {
    /// Open a renderer on the first back end of `choice` that works. `physics`' model gets the
    /// render look applied first.
    pub fn open(
        physics: &mut Physics,
        camera: &str,
        width: usize,
        height: usize,
        choice: GlChoice,
        look: RenderLook,
    ) -> Result<Renderer, RenderError> {
        let camera_id = physics
            .model()
            .name_to_id(MjtObjBase::mjOBJ_CAMERA, camera)
            .ok_or_else(|| RenderError::NoCamera(camera.to_string()))?;
        if width == 0 || height == 0 || width > MAX_RENDER_SIZE || height > MAX_RENDER_SIZE {
            return Err(RenderError::TooLarge {
                width,
                height,
                offwidth: MAX_RENDER_SIZE,
                offheight: MAX_RENDER_SIZE,
            });
        }
        // MuJoCo's off-screen buffer must be at least the image (or the image is silently
        // cropped to black), and a larger one costs time on a software rasteriser: size it to
        // the image before this renderer's context is made.
        {
            let global = &mut physics.model_vis_mut().global;
            global.offwidth = width as i32;
            global.offheight = height as i32;
        }
        let mut tried = Vec::new();
        for &backend in choice.candidates() {
            apply_look(physics, look, backend);
            let made = match backend {
                GlBackend::Egl => {
                    EglRenderer::new(physics.model(), camera_id, width, height).map(Renderer::Egl)
                }
                GlBackend::Osmesa => OsmesaRenderer::new(physics.model(), camera_id, width, height)
                    .map(Renderer::Osmesa),
            };
            match made {
                Ok(r) => return Ok(r),
                Err(why) => tried.push((backend, why)),
            }
        }
        Err(RenderError::NoBackend { tried })
    }

    /// The back end in use.
    pub fn backend(&self) -> GlBackend {
        match self {
            Renderer::Egl(_) => GlBackend::Egl,
            Renderer::Osmesa(_) => GlBackend::Osmesa,
        }
    }

    /// (width, height) of the images.
    pub fn size(&self) -> (usize, usize) {
        match self {
            Renderer::Egl(r) => r.size(),
            Renderer::Osmesa(r) => r.size(),
        }
    }

    /// The GL_RENDERER string of the context (e.g. "llvmpipe (LLVM 15.0.6, 256 bits)").
    pub fn gl_renderer(&mut self) -> Option<String> {
        match self {
            Renderer::Egl(r) => r.gl_renderer(),
            Renderer::Osmesa(r) => r.gl_renderer(),
        }
    }

    /// Render the current state; returns the image as H x W x 3 RGB bytes, top row first.
    pub fn render(&mut self, physics: &mut Physics) -> Result<&[u8], RenderError> {
        match self {
            Renderer::Egl(r) => r.render(physics),
            Renderer::Osmesa(r) => r.render(physics),
        }
    }
}

/// Try each back end on a tiny model; returns (back end, Ok(GL renderer string) or the reason).
/// Used by `doctor`.
pub fn probe_backends() -> Vec<(GlBackend, Result<String, String>)> {
    const PROBE: &str = r#"<mujoco><visual><global offwidth="16" offheight="16"/></visual>
        <worldbody><light pos="0 0 3"/><camera name="c" pos="0 -2 0" zaxis="0 -1 0"/>
        <geom type="sphere" size="0.3" rgba="1 0 0 1"/></worldbody></mujoco>"#;
    GlBackend::ALL
        .iter()
        .map(|&b| {
            let res = (|| {
                let model = MjModel::from_xml_string(PROBE).map_err(|e| error_chain(&e))?;
                let mut physics = MjData::new(Box::new(model));
                physics.forward();
                let choice = match b {
                    GlBackend::Egl => GlChoice::Egl,
                    GlBackend::Osmesa => GlChoice::Osmesa,
                };
                let mut r = Renderer::open(&mut physics, "c", 16, 16, choice, RenderLook::Cheap)
                    .map_err(|e| match e {
                        RenderError::NoBackend { tried } => tried
                            .into_iter()
                            .map(|(_, w)| w)
                            .collect::<Vec<_>>()
                            .join("; "),
                        other => other.to_string(),
                    })?;
                r.render(&mut physics).map_err(|e| e.to_string())?;
                Ok(r.gl_renderer().unwrap_or_else(|| "context opened".into()))
            })();
            (b, res)
        })
        .collect()
}

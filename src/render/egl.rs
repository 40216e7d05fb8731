//! EGL back end: mujoco-rs's off-screen renderer (glutin on the EGL device platform).

use std::ffi::{CStr, c_char, c_void};

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use super::{GlBackend, Physics, RenderError, error_chain};

const GL_RENDERER: u32 = 0x1F01;

/// Renders one fixed camera through EGL.
pub struct EglRenderer {
    inner: MjRenderer,
    width: usize,
    height: usize,
}

impl EglRenderer {
    /// Open an EGL context and a MuJoCo rendering context for `model`.
    pub fn new(
        model: &MjModel,
        camera_id: usize,
        width: usize,
        height: usize,
    ) -> Result<Self, String> {
        let inner = MjRenderer::builder()
            .width(width as u32)
            .height(height as u32)
            .num_visual_internal_geom(16)
            .camera(MjvCamera::new_fixed(camera_id))
            .build(model)
            .map_err(|e| error_chain(&e))?;
        Ok(Self {
            inner,
            width,
            height,
        })
    }

    /// (width, height).
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Render; H x W x 3 RGB, top row first.
    pub fn render(&mut self, physics: &mut Physics) -> Result<&[u8], RenderError> {
        let fail = |e: &dyn std::error::Error| RenderError::Failed {
            backend: GlBackend::Egl,
            reason: error_chain(e),
        };
        self.inner.sync_data(physics).map_err(|e| fail(&e))?;
        self.inner.render().map_err(|e| fail(&e))?;
        self.inner.rgb_flat().ok_or_else(|| RenderError::Failed {
            backend: GlBackend::Egl,
            reason: "RGB rendering disabled".into(),
        })
    }

    /// GL_RENDERER of the current context (the renderer's context is current after render).
    pub fn gl_renderer(&mut self) -> Option<String> {
        // SAFETY: libEGL is already loaded by glutin; eglGetProcAddress may return core GL
        // functions on Mesa and NVIDIA (EGL_KHR_get_all_proc_addresses). The context made
        // current by the last render is current on this thread.
        unsafe {
            let lib = libloading::Library::new("libEGL.so.1").ok()?;
            let gpa: libloading::Symbol<unsafe extern "C" fn(*const c_char) -> *mut c_void> =
                lib.get(b"eglGetProcAddress\0").ok()?;
            let f = gpa(c"glGetString".as_ptr());
            if f.is_null() {
                return None;
            }
            let gl_get_string: unsafe extern "C" fn(u32) -> *const c_char = std::mem::transmute(f);
            let s = gl_get_string(GL_RENDERER);
            (!s.is_null()).then(|| CStr::from_ptr(s).to_string_lossy().into_owned())
        }
    }
}

/// Whether an EGL device other than Mesa's software one is likely present (an NVIDIA or DRM
/// render node), used by the `auto` render look.
pub(super) fn hardware_egl_likely() -> bool {
    std::path::Path::new("/dev/nvidia0").exists()
}

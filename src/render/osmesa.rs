//! OSMesa back end: mujoco-rs has none, so this opens a libOSMesa context on a client-side
//! buffer and drives MuJoCo's own `mjr_*` rendering through mujoco-rs's wrappers.

use std::ffi::{CStr, c_char, c_void};
use std::sync::OnceLock;

use libloading::os::unix::{Library, RTLD_GLOBAL, RTLD_NOW};
use mujoco_rs::prelude::*;

use super::{GlBackend, Physics, RenderError};

const GL_RGBA: u32 = 0x1908;
const GL_UNSIGNED_BYTE: u32 = 0x1401;
const GL_VERSION: u32 = 0x1F02;
const GL_RENDERER: u32 = 0x1F01;

type OsMesaContext = *mut c_void;

struct Api {
    _lib: Library,
    create: unsafe extern "C" fn(u32, i32, i32, i32, OsMesaContext) -> OsMesaContext,
    make_current: unsafe extern "C" fn(OsMesaContext, *mut c_void, u32, i32, i32) -> u8,
    destroy: unsafe extern "C" fn(OsMesaContext),
    get_string: unsafe extern "C" fn(u32) -> *const c_char,
}

// SAFETY: the function pointers and the library handle are plain process-wide data.
unsafe impl Send for Api {}
unsafe impl Sync for Api {}

fn api() -> Result<&'static Api, String> {
    static API: OnceLock<Result<Api, String>> = OnceLock::new();
    API.get_or_init(|| {
        // RTLD_GLOBAL so MuJoCo's GL loader can find the GL entry points in libOSMesa.
        let lib = ["libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"]
            .iter()
            .find_map(|n| unsafe { Library::open(Some(n), RTLD_NOW | RTLD_GLOBAL) }.ok())
            .ok_or_else(|| "libOSMesa.so.8 could not be loaded (not installed)".to_string())?;
        // SAFETY: the symbols have these C signatures in every libOSMesa.
        unsafe {
            let create = *lib
                .get(b"OSMesaCreateContextExt\0")
                .map_err(|e| format!("OSMesaCreateContextExt: {e}"))?;
            let make_current = *lib
                .get(b"OSMesaMakeCurrent\0")
                .map_err(|e| format!("OSMesaMakeCurrent: {e}"))?;
            let destroy = *lib
                .get(b"OSMesaDestroyContext\0")
                .map_err(|e| format!("OSMesaDestroyContext: {e}"))?;
            let get_string = *lib
                .get(b"glGetString\0")
                .map_err(|e| format!("glGetString: {e}"))?;
            Ok(Api {
                _lib: lib,
                create,
                make_current,
                destroy,
                get_string,
            })
        }
    })
    .as_ref()
    .map_err(Clone::clone)
}

/// Renders one fixed camera through OSMesa.
pub struct OsmesaRenderer {
    api: &'static Api,
    ctx: OsMesaContext,
    /// The colour buffer OSMesa draws the default framebuffer into (RGBA).
    _buffer: Vec<u8>,
    scene: MjvScene,
    context: Option<MjrContext>,
    camera: MjvCamera,
    option: MjvOption,
    rgb: Vec<u8>,
    width: usize,
    height: usize,
}

impl OsmesaRenderer {
    /// Open an OSMesa context and a MuJoCo rendering context for `model`.
    pub fn new(
        model: &MjModel,
        camera_id: usize,
        width: usize,
        height: usize,
    ) -> Result<Self, String> {
        let api = api()?;
        // SAFETY: plain C calls; the context is checked for null.
        let ctx = unsafe { (api.create)(GL_RGBA, 24, 8, 0, std::ptr::null_mut()) };
        if ctx.is_null() {
            return Err("OSMesaCreateContextExt returned no context".into());
        }
        let mut buffer = vec![0u8; width * height * 4];
        // SAFETY: buffer holds width*height RGBA bytes and outlives the context's use of it.
        let ok = unsafe {
            (api.make_current)(
                ctx,
                buffer.as_mut_ptr().cast(),
                GL_UNSIGNED_BYTE,
                width as i32,
                height as i32,
            )
        };
        if ok == 0 {
            unsafe { (api.destroy)(ctx) };
            return Err("OSMesaMakeCurrent failed".into());
        }
        // MuJoCo stops the process if it cannot load GL: check the context answers first.
        let version = unsafe { (api.get_string)(GL_VERSION) };
        if version.is_null() {
            unsafe { (api.destroy)(ctx) };
            return Err("the OSMesa context reports no GL version".into());
        }
        // SAFETY: the OSMesa context was made current on this thread above.
        let mut context = unsafe { MjrContext::new(model) };
        context.offscreen();
        let scene = MjvScene::new(model, model.ffi().ngeom as usize + 16);
        Ok(Self {
            api,
            ctx,
            _buffer: buffer,
            scene,
            context: Some(context),
            camera: MjvCamera::new_fixed(camera_id),
            option: MjvOption::default(),
            rgb: vec![0u8; width * height * 3],
            width,
            height,
        })
    }

    /// (width, height).
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    fn make_current(&mut self) -> Result<(), RenderError> {
        // SAFETY: ctx and buffer are alive and sized as when the context was made.
        let ok = unsafe {
            (self.api.make_current)(
                self.ctx,
                self._buffer.as_mut_ptr().cast(),
                GL_UNSIGNED_BYTE,
                self.width as i32,
                self.height as i32,
            )
        };
        if ok == 0 {
            return Err(RenderError::Failed {
                backend: GlBackend::Osmesa,
                reason: "OSMesaMakeCurrent failed".into(),
            });
        }
        Ok(())
    }

    /// Render; H x W x 3 RGB, top row first.
    pub fn render(&mut self, physics: &mut Physics) -> Result<&[u8], RenderError> {
        self.make_current()?;
        let context = self.context.as_ref().expect("context lives until drop");
        self.scene.update(
            physics,
            &self.option,
            &MjvPerturb::default(),
            &mut self.camera,
        );
        let vp = MjrRectangle::new(0, 0, self.width as i32, self.height as i32);
        self.scene.render(&vp, context);
        context
            .read_pixels(Some(&mut self.rgb), None, &vp)
            .map_err(|e| RenderError::Failed {
                backend: GlBackend::Osmesa,
                reason: e.to_string(),
            })?;
        flip_rows(&mut self.rgb, self.width * 3);
        Ok(&self.rgb)
    }

    /// GL_RENDERER of this context.
    pub fn gl_renderer(&mut self) -> Option<String> {
        self.make_current().ok()?;
        // SAFETY: a context is current; glGetString returns a static string or null.
        let s = unsafe { (self.api.get_string)(GL_RENDERER) };
        (!s.is_null()).then(|| unsafe { CStr::from_ptr(s) }.to_string_lossy().into_owned())
    }
}

impl Drop for OsmesaRenderer {
    fn drop(&mut self) {
        // mjr_freeContext needs the context current; then the OSMesa context goes.
        if self.make_current().is_ok() {
            drop(self.context.take());
        } else {
            std::mem::forget(self.context.take());
        }
        // SAFETY: ctx was created by OSMesaCreateContextExt and is destroyed once.
        unsafe { (self.api.destroy)(self.ctx) };
    }
}

/// Flip an image upside down in place (OpenGL reads bottom row first).
pub(crate) fn flip_rows(buf: &mut [u8], row: usize) {
    let h = buf.len() / row;
    for y in 0..h / 2 {
        let (top, bottom) = buf.split_at_mut((h - 1 - y) * row);
        top[y * row..(y + 1) * row].swap_with_slice(&mut bottom[..row]);
    }
}

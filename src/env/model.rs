//! Compiling a task's model (embedded, or from the Control Suite's folder, checked), and
//! MuJoCo's log messages, kept rather than printed.

use mujoco_rs::prelude::*;

use super::EnvError;
use super::task::{self, ModelSource, suite_dir};

/// Compiles a task's model. MuJoCo's warnings go to [`mujoco_log`] (none reach the terminal
/// or a MUJOCO_LOG.TXT file).
pub fn load_model(source: ModelSource) -> Result<MjModel, EnvError> {
    route_mujoco_log();
    match source {
        ModelSource::Embedded(xml) => {
            MjModel::from_xml_string(xml).map_err(|e| EnvError::Model(e.to_string()))
        }
        ModelSource::Suite(file) => {
            let dir = suite_dir().ok_or_else(|| {
                EnvError::Model(format!(
                    "{file}: no Control Suite model directory (run scripts/setup-deps, or set \
                     DDPG_PIXELS_SUITE to dm_control's suite/ folder)"
                ))
            })?;
            let path = dir.join(file);
            if !path.is_file() {
                return Err(EnvError::Model(format!(
                    "{} is missing (run scripts/setup-deps, or set DDPG_PIXELS_SUITE to \
                     dm_control's suite/ folder)",
                    path.display()
                )));
            }
            if std::env::var_os(task::SUITE_UNCHECKED_VAR).is_none_or(|v| v.is_empty() || v == "0")
            {
                task::verify_suite_files(&dir, file).map_err(EnvError::Model)?;
            }
            MjModel::from_xml(&path)
                .map_err(|e| EnvError::Model(format!("{}: {e}", path.display())))
        }
    }
}

/// MuJoCo's log messages of this process (warnings such as a deprecated attribute), in order.
static MUJOCO_LOG: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

/// The warnings MuJoCo reported so far (model loading, simulation). They are kept here rather
/// than printed; `DDPG_PIXELS_MUJOCO_LOG=1` also prints each to stderr.
pub fn mujoco_log() -> Vec<String> {
    MUJOCO_LOG.lock().map(|l| l.clone()).unwrap_or_default()
}

fn route_mujoco_log() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // SAFETY: installed once, before this process's first model load, from the thread
        // that loads it; the handler only locks a mutex and formats text.
        unsafe { mujoco_rs::logging::set_log_handler(on_mujoco_log) };
    });
}

/// `mjLogMessage` as MuJoCo 3.17 lays it out (mujoco-rs exposes no getter for the subject,
/// which holds a warning's text).
#[repr(C)]
struct RawLogMessage {
    level: std::os::raw::c_int,
    topic: std::os::raw::c_int,
    subject: [std::os::raw::c_char; 1024],
    body: *const std::os::raw::c_char,
    func: *const std::os::raw::c_char,
    file: *const std::os::raw::c_char,
    line: std::os::raw::c_int,
    timestamp: u8,
}

const _: () = assert!(
    std::mem::size_of::<RawLogMessage>() == std::mem::size_of::<mujoco_rs::prelude::MjLogMessage>()
);

/// A log message's subject (its text for a warning), empty when unreadable.
fn log_subject(msg: &mujoco_rs::prelude::MjLogMessage) -> String {
    // SAFETY: `RawLogMessage` has the C layout of `mjLogMessage` (same size, checked above);
    // the subject is a NUL-terminated array inside the message, which outlives this call.
    let raw = unsafe { &*(msg as *const _ as *const RawLogMessage) };
    let bytes: Vec<u8> = raw
        .subject
        .iter()
        .take_while(|&&c| c != 0)
        .map(|&c| c as u8)
        .collect();
    String::from_utf8_lossy(&bytes).trim().to_string()
}

fn on_mujoco_log(msg: &mujoco_rs::prelude::MjLogMessage) {
    let subject = log_subject(msg);
    let text = [msg.func(), Some(subject.as_str()), msg.body()]
        .into_iter()
        .flatten()
        .filter(|t| !t.is_empty())
        .collect::<Vec<_>>()
        .join(": ");
    let text = format!("{:?}: {text}", msg.level());
    if std::env::var_os("DDPG_PIXELS_MUJOCO_LOG").is_some() {
        eprintln!("mujoco: {text}");
    }
    if let Ok(mut l) = MUJOCO_LOG.lock() {
        l.push(text);
    }
}

//! ddpg-pixels: DDPG (Lillicrap et al. 2016) from pixels and from state on MuJoCo tasks,
//! with headless EGL/OSMesa rendering and libtorch (through `tch`) for the networks.
//!
//! Data flows one way: [`env`] knows nothing of the agent, [`replay`] knows nothing of the
//! networks, [`agent`] knows nothing of files, and [`train`] wires them together.

pub mod agent;
pub mod alloc;
pub mod cli;
pub mod doctor;
pub mod env;
pub mod hw;
pub mod obs;
pub mod render;
pub mod replay;
pub mod report;
pub mod sweep;
pub mod trace;
pub mod train;

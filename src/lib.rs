//! ddpg-pixels: DDPG (Lillicrap et al. 2016) from pixels and from state on MuJoCo tasks,
//! with headless EGL/OSMesa rendering and libtorch (through `tch`) for the networks.
//!
//! Data flows one way: [`obs`] holds the observation types the others share, [`env`] knows
//! nothing of the agent, [`replay`] knows nothing of the networks, [`agent`] learns from replay
//! batches and saves and loads its own files (checkpoints, policy files) but knows nothing of
//! run directories, and [`train`] wires them together in a run directory. [`report`] writes
//! metrics, plots, videos and comparisons, [`hw`] reads what the machine offers, and [`cli`]
//! is the command line over all of them.

pub mod agent;
pub mod alloc;
pub mod atomic;
pub mod cli;
pub mod compare;
pub mod doctor;
pub mod env;
pub mod hex;
pub mod hw;
pub mod obs;
pub mod render;
pub mod replay;
pub mod report;
pub mod sweep;
pub mod trace;
pub mod train;

//! The run directory: created once and never overwritten without --force; config.toml with
//! every resolved value and the program's version and commit; checkpoints written to a
//! temporary directory and swapped in, so a crash mid-write leaves the previous one whole.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::config::TrainConfig;
use super::state::LoopState;
use super::{RunSummary, TrainError};
use crate::report::MetricsFiles;

/// Metadata written beside the config.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Meta {
    /// Program version.
    pub version: String,
    /// Git commit the program was built from ("unknown" outside a checkout).
    pub commit: String,
    /// When the run was created (seconds since the Unix epoch).
    pub created_unix: u64,
    /// The command line that created it.
    pub command: String,
}

impl Meta {
    /// Metadata of this program now.
    pub fn now(command: &str) -> Meta {
        Meta {
            version: env!("CARGO_PKG_VERSION").to_string(),
            commit: option_env!("DDPG_PIXELS_GIT_COMMIT")
                .unwrap_or("unknown")
                .to_string(),
            created_unix: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            command: command.to_string(),
        }
    }
}

/// A run directory. One made by [`RunDir::claim`], [`RunDir::create`] or [`RunDir::open`] holds the directory's
/// lock (an exclusive `flock` on its `.lock` file) until it is dropped, so that no second
/// process trains into, resumes or overwrites a run that one is training.
pub struct RunDir {
    /// Its path.
    pub path: PathBuf,
    _lock: Option<std::fs::File>,
}

/// The file whose `flock` marks a run directory in use; it holds the owner's process id.
pub const LOCK_FILE: &str = ".lock";

/// The run's settings, every value resolved, with its `[meta]`.
pub const CONFIG_FILE: &str = "config.toml";
/// The end-of-run summary ([`crate::train::RunSummary`]), written when a run finishes.
pub const SUMMARY_FILE: &str = "summary.json";
/// A row per training episode and per evaluation, as CSV.
pub const METRICS_CSV: &str = "metrics.csv";
/// The same rows as JSON lines.
pub const METRICS_JSONL: &str = "metrics.jsonl";
/// TensorBoard's event files.
pub const TENSORBOARD_DIR: &str = "tb";
/// Rollout videos.
pub const VIDEOS_DIR: &str = "videos";
/// Plots.
pub const PLOTS_DIR: &str = "plots";
/// The learning curve under [`PLOTS_DIR`].
pub const LEARNING_CURVE: &str = "learning_curve.png";
/// The checkpoints, a directory each.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// A checkpoint's whole agent: networks, optimisers, noise.
pub const AGENT_FILE: &str = "agent.ckpt";
/// A checkpoint's policy file: the acting weights and the policy's description.
pub const POLICY_FILE: &str = "policy.safetensors";
/// A latest checkpoint's replay buffer.
pub const REPLAY_FILE: &str = "replay.bin";
/// A latest checkpoint's loop state ([`LoopState`]).
pub const TRAINER_FILE: &str = "trainer.json";
/// A best checkpoint's step and evaluation.
pub const INFO_FILE: &str = "info.json";

/// The files of one checkpoint directory (`checkpoints/best`, `checkpoints/latest`, or the
/// temporary directory a checkpoint is written into).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckpointDir {
    /// Its path.
    pub path: PathBuf,
}

/// What a run's JSON files record of its progress, each field read where the file has it:
/// the env step a checkpoint was saved at, the total it was going to, the episodes begun, and
/// a finished run's last evaluation and wall-clock.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
struct Progress {
    step: Option<u64>,
    steps: Option<u64>,
    episode: Option<u64>,
    final_eval: Option<f64>,
    wall_seconds: Option<f64>,
}

/// The [`Progress`] fields of a JSON file; all absent where it is missing or does not read.
fn progress(path: &Path) -> Progress {
    std::fs::read(path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default()
}

impl CheckpointDir {
    /// The checkpoint directory that holds checkpoint file `file` (an agent checkpoint or a
    /// policy file), where it has one of those names.
    pub fn of_file(file: &Path) -> Option<CheckpointDir> {
        let name = file.file_name()?;
        let path = file.parent()?.to_path_buf();
        (name == AGENT_FILE || name == POLICY_FILE).then_some(CheckpointDir { path })
    }

    /// Whether `file` is named as a policy file (acting weights only) rather than an agent
    /// checkpoint.
    pub fn is_policy_file(file: &Path) -> bool {
        file.file_name().is_some_and(|n| n == POLICY_FILE)
    }

    /// The whole agent.
    pub fn agent(&self) -> PathBuf {
        self.path.join(AGENT_FILE)
    }

    /// The policy file.
    pub fn policy(&self) -> PathBuf {
        self.path.join(POLICY_FILE)
    }

    /// The replay buffer (latest checkpoints that save it).
    pub fn replay(&self) -> PathBuf {
        self.path.join(REPLAY_FILE)
    }

    /// The loop state (latest checkpoints).
    pub fn trainer(&self) -> PathBuf {
        self.path.join(TRAINER_FILE)
    }

    /// The step and evaluation (best checkpoints).
    pub fn info(&self) -> PathBuf {
        self.path.join(INFO_FILE)
    }

    /// Whether it holds a loop state, as a whole latest checkpoint does.
    pub fn has_trainer(&self) -> bool {
        self.trainer().is_file()
    }

    /// Reads the loop state.
    pub fn read_trainer(&self) -> Result<LoopState, TrainError> {
        let path = self.trainer();
        let bytes = std::fs::read(&path).map_err(|e| TrainError::io(&path, e))?;
        serde_json::from_slice(&bytes).map_err(|e| {
            TrainError::Input(format!(
                "corrupt checkpoint {}: {TRAINER_FILE}: {e}",
                self.path.display()
            ))
        })
    }

    /// Writes the loop state.
    pub fn write_trainer(&self, st: &LoopState) -> Result<(), TrainError> {
        write_atomic(&self.trainer(), &serde_json::to_vec(st).expect("json"))
    }

    /// Writes a best checkpoint's step and evaluation.
    pub fn write_info(&self, step: u64, eval_mean: Option<f64>) -> Result<(), TrainError> {
        let json =
            serde_json::to_vec_pretty(&serde_json::json!({"step": step, "eval_mean": eval_mean}))
                .expect("json");
        write_atomic(&self.info(), &json)
    }

    /// The env step the checkpoint was saved at, from its info or loop state, if recorded.
    pub fn saved_step(&self) -> Option<u64> {
        [self.info(), self.trainer()]
            .iter()
            .find_map(|f| progress(f).step)
    }

    /// From the loop state, if it records them: the env step it was saved at, and the total
    /// the run was going to.
    pub fn progress(&self) -> (Option<u64>, Option<u64>) {
        let p = progress(&self.trainer());
        (p.step, p.steps)
    }

    /// The training episodes begun, from the loop state, if it records them.
    pub fn episodes(&self) -> Option<u64> {
        progress(&self.trainer()).episode
    }
}

/// Takes the lock of the run directory `path` (which exists), or says which process holds it.
fn lock(path: &Path) -> Result<std::fs::File, TrainError> {
    use std::io::{Read, Seek, Write};
    use std::os::fd::AsRawFd;
    let lp = path.join(LOCK_FILE);
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&lp)
        .map_err(|e| TrainError::io(&lp, e))?;
    // SAFETY: flock on a file descriptor this function owns.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let err = std::io::Error::last_os_error();
        if err.raw_os_error() == Some(libc::EWOULDBLOCK) {
            let mut pid = String::new();
            let _ = f.read_to_string(&mut pid);
            return Err(TrainError::Input(format!(
                "run directory {} is in use by another ddpg-pixels process (pid {}); wait for it \
                 to finish or stop it (Ctrl-C saves a checkpoint) first",
                path.display(),
                pid.trim()
            )));
        }
        return Err(TrainError::io(&lp, err));
    }
    let written = f
        .set_len(0)
        .and_then(|()| f.rewind())
        .and_then(|()| write!(f, "{}", std::process::id()))
        .and_then(|()| f.flush());
    written.map_err(|e| TrainError::io(&lp, e))?;
    Ok(f)
}

/// Whether a process holds the lock of the run directory `path` now (it is training there).
/// A directory without a lock file, or one that cannot be opened, is not in use.
pub fn in_use(path: &Path) -> bool {
    use std::os::fd::AsRawFd;
    let Ok(f) = std::fs::File::open(path.join(LOCK_FILE)) else {
        return false;
    };
    // SAFETY: flock on a file descriptor this function owns; the shared lock it may take is
    // released when `f` closes.
    let rc = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) };
    rc != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::EWOULDBLOCK)
}

impl RunDir {
    /// A handle on the run directory `path` for reading (its checkpoints, say), without its
    /// lock.
    pub fn unlocked(path: &Path) -> RunDir {
        RunDir {
            path: path.to_path_buf(),
            _lock: None,
        }
    }

    /// Whether `path` is a run directory: it holds a config.toml.
    pub fn is_run(path: &Path) -> bool {
        path.join(CONFIG_FILE).is_file()
    }

    /// Its settings.
    pub fn config_file(&self) -> PathBuf {
        self.path.join(CONFIG_FILE)
    }

    /// Its end-of-run summary.
    pub fn summary_file(&self) -> PathBuf {
        self.path.join(SUMMARY_FILE)
    }

    /// Its metrics: the CSV, the JSON lines and the TensorBoard events.
    pub fn metrics(&self) -> MetricsFiles {
        MetricsFiles {
            csv: self.path.join(METRICS_CSV),
            jsonl: self.path.join(METRICS_JSONL),
            tensorboard: self.path.join(TENSORBOARD_DIR),
        }
    }

    /// Its rollout videos.
    pub fn videos_dir(&self) -> PathBuf {
        self.path.join(VIDEOS_DIR)
    }

    /// Its learning-curve plot.
    pub fn learning_curve(&self) -> PathBuf {
        self.path.join(PLOTS_DIR).join(LEARNING_CURVE)
    }

    /// Its checkpoint `which`, whether saved or not.
    pub fn checkpoint(&self, which: Checkpoint) -> CheckpointDir {
        CheckpointDir {
            path: self.path.join(CHECKPOINTS_DIR).join(which.name()),
        }
    }

    /// Whether it has a summary: the run finished.
    pub fn finished(&self) -> bool {
        self.summary_file().is_file()
    }

    /// The env steps its summary records, where it has one that records them.
    pub fn finished_steps(&self) -> Option<u64> {
        progress(&self.summary_file()).steps
    }

    /// The last evaluation's mean return and the wall-clock seconds its summary records,
    /// each where it has one that records it.
    pub fn finished_eval_and_wall(&self) -> (Option<f64>, Option<f64>) {
        let p = progress(&self.summary_file());
        (p.final_eval, p.wall_seconds)
    }

    /// Its summary: `None` where it has none (it has not finished), an error where the file
    /// does not read.
    pub fn read_summary(&self) -> Option<Result<RunSummary, String>> {
        let bytes = std::fs::read(self.summary_file()).ok()?;
        Some(serde_json::from_slice(&bytes).map_err(|e| e.to_string()))
    }

    /// Writes its summary.
    pub fn write_summary(&self, s: &RunSummary) -> Result<(), TrainError> {
        write_atomic(
            &self.summary_file(),
            &serde_json::to_vec_pretty(s).expect("json"),
        )
    }

    /// Whether it holds training output that only a checkpoint could resume: metrics rows or
    /// a best checkpoint.
    pub fn has_progress(&self) -> bool {
        self.metrics().jsonl.is_file() || self.checkpoint(Checkpoint::Best).path.is_dir()
    }

    /// Create a new run directory, locked: [`RunDir::claim`], then [`RunDir::clear`].
    pub fn create(path: &Path, force: bool) -> Result<RunDir, TrainError> {
        let dir = RunDir::claim(path, force)?;
        dir.clear()?;
        Ok(dir)
    }

    /// Take `path` for a new run: create it if it is missing, and take its lock. An existing
    /// non-empty directory is an error unless `force`; its files stay as they are until
    /// [`RunDir::clear`].
    pub fn claim(path: &Path, force: bool) -> Result<RunDir, TrainError> {
        if path.exists() && !path.is_dir() {
            return Err(TrainError::Input(format!(
                "--out {} is a file, not a directory",
                path.display()
            )));
        }
        if path.exists() {
            // Empty, or holding only a lock file (left by a run that failed to start).
            let empty = std::fs::read_dir(path)
                .map(|mut d| d.all(|e| e.is_ok_and(|e| e.file_name() == LOCK_FILE)))
                .unwrap_or(false);
            if !empty && !force {
                return Err(TrainError::Input(format!(
                    "run directory {} already exists; pick another --out, resume it with --resume {}, or pass --force to overwrite",
                    path.display(),
                    path.display()
                )));
            }
            return Ok(RunDir {
                path: path.to_path_buf(),
                _lock: Some(lock(path)?),
            });
        }
        std::fs::create_dir_all(path).map_err(|e| TrainError::io(path, e))?;
        match lock(path) {
            Ok(l) => Ok(RunDir {
                path: path.to_path_buf(),
                _lock: Some(l),
            }),
            Err(e) => {
                // The folder was made here: leave none behind.
                let _ = std::fs::remove_dir_all(path);
                Err(e)
            }
        }
    }

    /// Remove the files this program writes into a run directory (an earlier run's, where
    /// [`RunDir::claim`] was forced over one) and make the subdirectories of a new run.
    pub fn clear(&self) -> Result<(), TrainError> {
        let path = &self.path;
        for sub in [CHECKPOINTS_DIR, VIDEOS_DIR, PLOTS_DIR, TENSORBOARD_DIR] {
            let p = path.join(sub);
            if p.exists() {
                std::fs::remove_dir_all(&p).map_err(|e| TrainError::io(&p, e))?;
            }
        }
        for f in [METRICS_CSV, METRICS_JSONL, SUMMARY_FILE, CONFIG_FILE] {
            let p = path.join(f);
            if p.exists() {
                std::fs::remove_file(&p).map_err(|e| TrainError::io(&p, e))?;
            }
        }
        for sub in [CHECKPOINTS_DIR, VIDEOS_DIR, PLOTS_DIR] {
            std::fs::create_dir_all(path.join(sub))
                .map_err(|e| TrainError::io(&path.join(sub), e))?;
        }
        Ok(())
    }

    /// Open an existing run directory for resume, locked.
    pub fn open(path: &Path) -> Result<RunDir, TrainError> {
        if !RunDir::is_run(path) {
            return Err(TrainError::Input(format!(
                "{} is not a run directory (no config.toml); --resume takes a directory made by `ddpg-pixels train`",
                path.display()
            )));
        }
        Ok(RunDir {
            path: path.to_path_buf(),
            _lock: Some(lock(path)?),
        })
    }

    /// A fresh default name under `runs/`: task_obs_preset_seedN, with -2, -3... if taken.
    pub fn default_path(cfg: &TrainConfig) -> PathBuf {
        let base = format!(
            "{}_{}_{}_seed{}",
            cfg.env.task, cfg.env.obs, cfg.preset, cfg.seed
        );
        let mut p = PathBuf::from("runs").join(&base);
        let mut k = 2;
        while p.exists() {
            p = PathBuf::from("runs").join(format!("{base}-{k}"));
            k += 1;
        }
        p
    }

    /// Write config.toml: `[meta]` and then every config value.
    pub fn write_config(&self, cfg: &TrainConfig, meta: &Meta) -> Result<(), TrainError> {
        let mut t = cfg.to_toml();
        t.insert(
            "meta".into(),
            toml::Value::try_from(meta).expect("meta serialises"),
        );
        let text = format!(
            "# ddpg-pixels run configuration: every resolved value. `ddpg-pixels train --config` takes this file\n# (the [meta] table is ignored there).\n{}",
            toml::to_string_pretty(&t).expect("config serialises")
        );
        write_atomic(&self.config_file(), text.as_bytes())
    }

    /// Read config.toml back (without its meta).
    pub fn read_config(&self) -> Result<TrainConfig, TrainError> {
        read_config_file(&self.config_file())
    }

    /// The latest checkpoint (falls back to the previous one if a swap was cut).
    pub fn latest(&self) -> Option<CheckpointDir> {
        let c = self.path.join(CHECKPOINTS_DIR);
        let name = Checkpoint::Latest.name();
        [c.join(name), c.join(format!(".{name}.old"))]
            .into_iter()
            .map(|path| CheckpointDir { path })
            .find(CheckpointDir::has_trainer)
    }

    /// Write a checkpoint directory through `write` into a temporary directory, then swap it in
    /// as `checkpoints/<name>`.
    pub fn save_checkpoint(
        &self,
        which: Checkpoint,
        write: impl FnOnce(&CheckpointDir) -> Result<(), TrainError>,
    ) -> Result<PathBuf, TrainError> {
        let c = self.path.join(CHECKPOINTS_DIR);
        let name = which.name();
        let tmp = c.join(format!(".{name}.tmp"));
        let old = c.join(format!(".{name}.old"));
        let dst = c.join(name);
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
        if let Err(e) = write(&CheckpointDir { path: tmp.clone() }) {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
        remove_any(&old);
        // Whatever holds the name (a checkpoint, or a file or link put there) moves aside;
        // `symlink_metadata` sees a dangling link, which `exists` does not.
        if std::fs::symlink_metadata(&dst).is_ok() {
            std::fs::rename(&dst, &old).map_err(|e| TrainError::io(&dst, e))?;
        }
        std::fs::rename(&tmp, &dst).map_err(|e| TrainError::io(&dst, e))?;
        remove_any(&old);
        Ok(dst)
    }
}

/// Removes `path` if it exists: a directory with its contents, or a file or link (a link
/// itself, not what it points to). Errors are ignored.
fn remove_any(path: &Path) {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => {
            let _ = std::fs::remove_dir_all(path);
        }
        Ok(_) => {
            let _ = std::fs::remove_file(path);
        }
        Err(_) => {}
    }
}

/// Read a config.toml (a run's, or a user's file with the same keys) ignoring `[meta]`.
pub fn read_config_file(path: &Path) -> Result<TrainConfig, TrainError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| TrainError::Input(format!("cannot read {}: {e}", path.display())))?;
    let mut t: toml::Table = text.parse().map_err(|e| {
        TrainError::Input(format!(
            "{} is not valid TOML{}",
            path.display(),
            super::config::toml_error(&text, &e)
        ))
    })?;
    t.remove("meta");
    TrainConfig::from_toml(t).map_err(|e| TrainError::Input(format!("{}: {e}", path.display())))
}

/// Writes `path` atomically ([`crate::atomic::write`]).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    crate::atomic::write(path, bytes).map_err(|e| TrainError::io(path, e))
}

/// Which checkpoint of a run (`checkpoints/best` or `checkpoints/latest`; `--checkpoint`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
#[value(rename_all = "lowercase")]
pub enum Checkpoint {
    /// The one of the best evaluation so far.
    #[default]
    Best,
    /// The newest.
    Latest,
}

impl Checkpoint {
    /// Its directory's name under `checkpoints/`, as `--checkpoint` spells it.
    pub fn name(self) -> &'static str {
        match self {
            Checkpoint::Best => "best",
            Checkpoint::Latest => "latest",
        }
    }
}

impl std::fmt::Display for Checkpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Checkpoint {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [Checkpoint::Best, Checkpoint::Latest]
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| format!("must be best or latest, not '{s}'"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run directory is held while its `RunDir` lives: another `create` (even with force)
    /// or `open` of it is refused, and it is free again once dropped. A folder holding only
    /// a lock file counts as empty.
    #[test]
    fn run_directories_are_locked_while_held() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("run");
        let held = RunDir::create(&path, false).unwrap();
        std::fs::write(RunDir::unlocked(&path).config_file(), "").unwrap();
        let pid = std::process::id().to_string();
        assert_eq!(std::fs::read_to_string(path.join(LOCK_FILE)).unwrap(), pid);
        for e in [
            RunDir::create(&path, true).err().unwrap(),
            RunDir::open(&path).err().unwrap(),
        ] {
            let m = e.to_string();
            assert!(
                m.contains("in use by another ddpg-pixels process") && m.contains(&pid),
                "{m}"
            );
        }
        assert!(RunDir::is_run(&path), "a held run lost a file");
        assert!(in_use(&path));
        drop(held);
        assert!(!in_use(&path), "the lock is released with its holder");
        assert!(!in_use(&tmp.path().join("missing")));
        RunDir::open(&path).unwrap();

        let only_lock = tmp.path().join("fresh");
        std::fs::create_dir_all(&only_lock).unwrap();
        std::fs::write(only_lock.join(LOCK_FILE), "1").unwrap();
        RunDir::create(&only_lock, false).unwrap();
        std::fs::write(only_lock.join("notes.txt"), "mine").unwrap();
        let m = RunDir::create(&only_lock, false).err().unwrap().to_string();
        assert!(m.contains("already exists"), "{m}");
    }

    /// A checkpoint is saved over whatever holds its name: an earlier checkpoint, a file, or
    /// a link that points nowhere; nothing of the swap is left beside it.
    #[test]
    fn checkpoints_replace_whatever_holds_their_name() {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunDir::create(&tmp.path().join("run"), false).unwrap();
        let c = run.path.join("checkpoints");
        let save = |k: &str| {
            run.save_checkpoint(Checkpoint::Best, |d| {
                std::fs::write(d.trainer(), k).map_err(|e| TrainError::io(&d.path, e))
            })
            .unwrap()
        };
        let check = |k: &str| {
            assert_eq!(
                std::fs::read_to_string(c.join("best/trainer.json")).unwrap(),
                k
            );
            let mut names: Vec<String> = std::fs::read_dir(&c)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            names.sort();
            assert_eq!(names, ["best"], "left beside it");
        };
        save("1");
        check("1");
        save("2");
        check("2");
        std::fs::remove_dir_all(c.join("best")).unwrap();
        std::os::unix::fs::symlink(tmp.path().join("nowhere"), c.join("best")).unwrap();
        save("3");
        check("3");
        std::fs::remove_dir_all(c.join("best")).unwrap();
        std::fs::write(c.join("best"), "a file").unwrap();
        save("4");
        check("4");
    }
}

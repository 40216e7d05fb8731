//! The Control Suite model files the tasks load are dm_control's own: each has a pinned
//! SHA-256, the installed folder matches them, and an edited copy is refused (in the library and
//! by the binary) unless DDPG_PIXELS_SUITE_UNCHECKED is set.

use std::path::Path;

use ddpg_pixels::env::task::{ModelSource, TASKS, suite_sha256, verify_suite_files};
use ddpg_pixels::env::{make_task, suite_dir};

// Only the child-process builder and the output text are needed here (the run helper is not).
#[allow(dead_code)]
mod common;
use common::{bin, text};

/// Every registered task's suite file, once each.
fn suite_files() -> Vec<&'static str> {
    let mut files: Vec<&str> = TASKS
        .iter()
        .filter_map(|t| match make_task(t.0).unwrap().model() {
            ModelSource::Suite(f) => Some(f),
            ModelSource::Embedded(_) => None,
        })
        .collect();
    files.sort();
    files.dedup();
    files
}

/// A copy of the installed suite files (the tasks' models and common/) in `to`.
fn copy_suite(to: &Path) {
    let from = suite_dir().expect("suite folder (scripts/setup-deps)");
    std::fs::create_dir_all(to.join("common")).unwrap();
    for f in suite_files().into_iter().chain([
        "common/materials.xml",
        "common/skybox.xml",
        "common/visual.xml",
    ]) {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
}

#[test]
fn every_suite_file_is_pinned_and_installed_as_pinned() {
    let files = suite_files();
    assert_eq!(files.len(), 6, "{files:?}");
    let dir = suite_dir().expect("suite folder (scripts/setup-deps)");
    for f in files {
        let h = suite_sha256(f).unwrap_or_else(|| panic!("{f} has no pinned SHA-256"));
        assert_eq!(h.len(), 64);
        verify_suite_files(&dir, f).unwrap();
    }
    assert!(suite_sha256("common/skybox.xml").is_some());
    assert!(suite_sha256("dog.xml").is_none());
}

#[test]
fn an_edited_suite_file_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    copy_suite(tmp.path());
    verify_suite_files(tmp.path(), "cheetah.xml").unwrap();

    // an edited task model: refused for its task only
    let cheetah = tmp.path().join("cheetah.xml");
    let original = std::fs::read_to_string(&cheetah).unwrap();
    std::fs::write(
        &cheetah,
        original.replace("size=\"100 .8 .5\"", "size=\"100 .8 5\""),
    )
    .unwrap();
    let e = verify_suite_files(tmp.path(), "cheetah.xml").unwrap_err();
    assert!(
        e.contains("cheetah.xml") && e.contains("setup-deps") && e.contains("1.0.52"),
        "{e}"
    );
    verify_suite_files(tmp.path(), "walker.xml").unwrap();
    std::fs::write(&cheetah, &original).unwrap();

    // an edited common file: refused for every task
    let sky = tmp.path().join("common/skybox.xml");
    let sky_xml = std::fs::read_to_string(&sky).unwrap();
    assert!(sky_xml.contains("width=\"800\""), "{sky_xml}");
    std::fs::write(&sky, sky_xml.replace("width=\"800\"", "width=\"100\"")).unwrap();
    for f in ["cheetah.xml", "pendulum.xml"] {
        let e = verify_suite_files(tmp.path(), f).unwrap_err();
        assert!(e.contains("skybox.xml"), "{e}");
    }

    // a missing common file
    std::fs::remove_file(&sky).unwrap();
    let e = verify_suite_files(tmp.path(), "walker.xml").unwrap_err();
    assert!(e.contains("skybox.xml"), "{e}");

    // a file that is not one of the pinned ones
    let e = verify_suite_files(tmp.path(), "dog.xml").unwrap_err();
    assert!(e.contains("not one of the pinned"), "{e}");
}

#[test]
fn the_binary_refuses_an_edited_model_unless_told() {
    let tmp = tempfile::tempdir().unwrap();
    let suite = tmp.path().join("suite");
    copy_suite(&suite);
    let cup = suite.join("ball_in_cup.xml");
    let model = std::fs::read_to_string(&cup).unwrap();
    std::fs::write(&cup, format!("{model}\n<!-- edited -->\n")).unwrap();
    let trace = |out: &str, unchecked: bool| {
        let mut c = bin();
        c.env("DDPG_PIXELS_SUITE", &suite);
        if unchecked {
            c.env("DDPG_PIXELS_SUITE_UNCHECKED", "1");
        } else {
            c.env_remove("DDPG_PIXELS_SUITE_UNCHECKED");
        }
        let out = tmp.path().join(out);
        c.args([
            "trace",
            "ball_in_cup_catch",
            "--steps",
            "2",
            "--frames",
            "0",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap()
    };
    let o = trace("refused", false);
    let t = text(&o);
    assert_ne!(o.status.code(), Some(0), "{t}");
    assert!(!t.contains("panicked"), "{t}");
    assert!(
        t.contains("ball_in_cup.xml") && t.contains("DDPG_PIXELS_SUITE_UNCHECKED"),
        "{t}"
    );
    assert!(!tmp.path().join("refused/trace.json").exists());

    let o = trace("allowed", true);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert!(tmp.path().join("allowed/trace.json").is_file());
}

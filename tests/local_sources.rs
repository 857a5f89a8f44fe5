//! A model source that is not on disk and looks like a local path is a
//! `NotFound` I/O error naming it, never a hub download. The relative paths
//! start in the package root, where `src/` and `tests/` are folders.

use std::io::ErrorKind;

use mcstereo::{Error, MCStereo};

#[test]
fn a_missing_local_path_is_not_found_and_named() {
    let sources = [
        "src/convx",           // a mistyped folder beside an existing one
        "tests/run/convx",     // more than owner/name
        "./convx",             // a leading dot
        "../convx",            // a parent folder
        "~/models/sceneflow",  // a leading ~, which is not expanded
        "someone/config.json", // named like a config
        "someone/kitti.PTH",   // named like weights
        "sceneflow.safetensors",
        "/no/such/folder",
    ];
    for source in sources {
        let e = load_error(source);
        let Error::Io { path, error } = &e else {
            panic!("{source}: {e:?}")
        };
        assert_eq!(error.kind(), ErrorKind::NotFound, "{source}: {e}");
        assert_eq!(path.to_str(), Some(source));
        assert!(e.to_string().starts_with(source), "{e}");
    }
}

/// The CLI adds where to get weights; the library says why a name was a path.
#[test]
fn a_missing_source_says_why_it_is_a_path() {
    let e = load_error("weights/nothing.pth");
    assert_eq!(e.to_string(), "weights/nothing.pth: does not exist");
    let e = load_error("~/sceneflow");
    assert!(e.to_string().contains("~ is not expanded"), "{e}");
    let e = load_error("src/convx");
    assert!(e.to_string().contains("a hub id is owner/name"), "{e}");
}

fn load_error(source: &str) -> Error {
    match MCStereo::builder().load(source) {
        Ok(_) => panic!("{source} loaded"),
        Err(e) => e,
    }
}

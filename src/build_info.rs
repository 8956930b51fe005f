//! What build.rs recorded about this build: git describe, target, model hashes, embedded board profiles.

include!(concat!(env!("OUT_DIR"), "/build_info.rs"));

/// Package version.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The long `--version` text: version, commit, target and the hash of every shipped model.
pub fn long_version() -> String {
    let mut s = format!("{VERSION}\ncommit: {GIT_DESCRIBE}\ntarget: {TARGET} ({PROFILE})\nmodels:");
    if MODEL_HASHES.is_empty() {
        s.push_str(" none shipped");
    }
    for (name, sha, size) in MODEL_HASHES {
        s.push_str(&format!("\n  {name}  sha256:{sha}  {size} bytes"));
    }
    s
}

/// The embedded text of board profile `name`.
pub fn board_text(name: &str) -> Option<&'static str> {
    BOARDS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

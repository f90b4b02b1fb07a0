//! Output paths checked before the work starts, so that a long run does not fail at its
//! end writing the result.

use std::path::Path;

use anyhow::{Context, Result, bail};

/// Checks that `path` can be written as a file (its directory exists and is writable, and
/// it is no directory), without changing an existing file.
pub fn check_file(path: &Path, option: &str) -> Result<()> {
    if path.is_dir() {
        bail!(
            "{option} {} is a directory: name the file to write, e.g. {}",
            path.display(),
            path.join("out").display()
        );
    }
    let existed = path.exists();
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("{option} {} cannot be written", path.display()))?;
    if !existed {
        let _ = std::fs::remove_file(path);
    }
    Ok(())
}

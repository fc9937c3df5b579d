//! What a deployment leaves on disk: its shared memory in /dev/shm (`<prefix>*`) and its
//! management files under the iceoryx2 root path. After a clean shutdown there must be none;
//! this lists what is left (for the report and the tests) and removes the folders that are
//! empty. It never removes a file: a file left behind is a leak to be seen, not hidden.

use std::path::Path;

fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, prefix, out);
            // Empty now: remove it (fails harmlessly when not empty).
            let _ = std::fs::remove_dir(&p);
        } else if e.file_name().to_string_lossy().contains(prefix) {
            out.push(p.display().to_string());
        }
    }
}

/// The files of the deployment still present; empty folders of its root path are removed.
pub fn remove_and_list(d: &flexdamp_runtime::ipc::Domain) -> Vec<String> {
    leftovers(&d.prefix, Path::new(&d.root_path))
}

/// The files of `prefix` in /dev/shm and under `root`; empty folders under and at `root` are removed.
pub fn leftovers(prefix: &str, root: &Path) -> Vec<String> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(e.path().display().to_string());
            }
        }
    }
    walk(root, prefix, &mut out);
    let _ = std::fs::remove_dir(root);
    out.sort();
    out
}

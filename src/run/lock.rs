//! run › lock: one writer per run folder, by an advisory lock on `RUN/.lock` that the kernel
//! releases when its holder ends, however it ends (`std::fs::File::try_lock`: `flock` on
//! Unix, `LockFileEx` on Windows — the way cargo locks its build folders).

use std::fs;
use std::io::{Read as _, Seek as _, Write as _};
use std::path::{Path, PathBuf};

/// The lock file's name in a run folder. It is never deleted while its folder exists: a lock
/// file unlinked while locked would let the next process lock a new file of the same name, and
/// two processes would each hold "the" lock.
pub const LOCK_FILE: &str = ".lock";

/// `RUN/.lock`, locked by the one process writing a run folder (which writes its process id
/// into it, for the message another process gets). Dropping it, or the process ending in any
/// way (a SIGKILL included), releases it at once; the file stays.
#[derive(Debug)]
pub struct RunLock {
    file: fs::File,
    path: PathBuf,
}

/// Why a run folder's lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds it.
    #[error(
        "{root} is being written by {holder} (it holds the lock {lock}): wait for it to end, or \
         stop it first"
    )]
    Held {
        root: String,
        lock: String,
        /// "process 1234", or "another process" when it has not written its id yet.
        holder: String,
    },
    /// The folder or the lock file could not be created, opened or locked.
    #[error("cannot take the lock {path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

impl RunLock {
    /// Takes the lock of the run folder `root` (creating the folder and the lock file if
    /// missing); an error naming the holder when another process (or this one) holds it.
    pub fn acquire(root: &Path) -> Result<RunLock, LockError> {
        let path = root.join(LOCK_FILE);
        let io = |source| LockError::Io {
            path: path.display().to_string(),
            source,
        };
        fs::create_dir_all(root).map_err(io)?;
        // The file may be replaced between opening and locking (a `--force` of an older build,
        // a user's `rm -rf`): lock, then check that the path still names the file locked.
        for _ in 0..8 {
            let mut file = fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(io)?;
            match file.try_lock() {
                Ok(()) => {}
                Err(fs::TryLockError::WouldBlock) => {
                    let mut text = String::new();
                    let _ = (&file).take(32).read_to_string(&mut text);
                    let holder = text
                        .trim()
                        .parse::<u32>()
                        .map_or("another process".to_string(), |pid| {
                            format!("process {pid}")
                        });
                    return Err(LockError::Held {
                        root: root.display().to_string(),
                        lock: path.display().to_string(),
                        holder,
                    });
                }
                Err(fs::TryLockError::Error(e)) => return Err(io(e)),
            }
            if !same_file(&file, &path) {
                continue;
            }
            file.set_len(0).map_err(io)?;
            file.rewind().map_err(io)?;
            writeln!(file, "{}", std::process::id()).map_err(io)?;
            file.sync_all().map_err(io)?;
            return Ok(RunLock { file, path });
        }
        Err(io(std::io::Error::other(
            "the lock file keeps being replaced while it is taken",
        )))
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Emptied first, so a process that takes it next without writing its id (another
        // tool's `flock`) is not named by this one's. Closing the file releases the lock too;
        // unlocking first makes it explicit.
        let _ = self.file.set_len(0);
        let _ = self.file.unlock();
    }
}

/// Whether `path` names the open `file` (the same device and inode on Unix; elsewhere the
/// path is taken to be the file, as nothing there replaces a locked file).
fn same_file(file: &fs::File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt as _;
        match (file.metadata(), fs::metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (file, path);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("pickplace-lock-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    /// One writer per run folder: a second take, even from this process, is refused naming
    /// the holder's id; dropping releases it and leaves the file in place; a lock file left by
    /// a process that ended (here: an older build's, holding a dead id) is simply taken.
    #[test]
    fn a_run_folder_has_one_writer() {
        let dir = tmp("one");
        let lock = RunLock::acquire(&dir).unwrap();
        let e = RunLock::acquire(&dir).unwrap_err().to_string();
        assert!(
            e.contains(&format!("being written by process {}", std::process::id())),
            "{e}"
        );
        drop(lock);
        assert!(dir.join(LOCK_FILE).is_file(), "the lock file stays");
        fs::write(dir.join(LOCK_FILE), "4000000\n").unwrap();
        let lock = RunLock::acquire(&dir).unwrap();
        assert_eq!(
            fs::read_to_string(dir.join(LOCK_FILE)).unwrap().trim(),
            std::process::id().to_string()
        );
        drop(lock);
        fs::remove_dir_all(dir).unwrap();
    }

    /// The lock is the kernel's: a child process holding it and killed with SIGKILL leaves it
    /// free at once, with no stale-lock check or note.
    #[cfg(unix)]
    #[test]
    fn a_killed_holder_frees_the_lock_at_once() {
        let dir = tmp("killed");
        fs::create_dir_all(&dir).unwrap();
        // A Python child holds it with flock(2), as std does on Unix, until it is killed (a
        // child of its own would keep the lock open: `flock CMD` forks, for one).
        let Ok(mut child) = std::process::Command::new("python3")
            .arg("-c")
            .arg(
                "import fcntl, sys, time\nf = open(sys.argv[1], 'a')\n\
                 fcntl.flock(f, fcntl.LOCK_EX)\ntime.sleep(30)",
            )
            .arg(dir.join(LOCK_FILE))
            .spawn()
        else {
            println!("no python3 here: skipped");
            return;
        };
        let started = std::time::Instant::now();
        while RunLock::acquire(&dir).is_ok() {
            assert!(
                started.elapsed().as_secs() < 10,
                "the child never took the lock"
            );
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(
            RunLock::acquire(&dir)
                .unwrap_err()
                .to_string()
                .contains("another process")
        );
        child.kill().unwrap();
        child.wait().unwrap();
        RunLock::acquire(&dir).expect("free as soon as its holder is gone");
        fs::remove_dir_all(dir).unwrap();
    }
}

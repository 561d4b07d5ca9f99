//! Helpers the integration tests share: the built binary, scratch folders, the CPU's SIMD
//! features (which floating-point results depend on) and a small digest.
#![allow(dead_code)] // each test binary uses its own part of this module

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the built `pickplace` with `args`.
pub fn pickplace(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(args)
        .output()
        .expect("the binary starts")
}

/// Runs `pickplace` in `dir` and panics with its stderr unless it succeeds; its stdout.
pub fn pickplace_ok_in(dir: &Path, args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the binary starts");
    assert!(
        o.status.success(),
        "pickplace {args:?} failed ({}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).expect("UTF-8 output")
}

/// A fresh, empty scratch folder for one test of one test binary (`suite`).
pub fn scratch(suite: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pickplace-{suite}-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// The SIMD features the hot loops and matrixmultiply choose their kernels by, e.g.
/// `avx512f+avx2+fma`: floating-point results are pinned per feature set.
pub fn cpu_features() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        let mut f = Vec::new();
        if std::arch::is_x86_feature_detected!("avx512f") {
            f.push("avx512f");
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            f.push("avx2");
        }
        if std::arch::is_x86_feature_detected!("fma") {
            f.push("fma");
        }
        f.join("+")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::env::consts::ARCH.to_string()
    }
}

/// FNV-1a 64.
pub struct Fnv(pub u64);

impl Fnv {
    pub fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    pub fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

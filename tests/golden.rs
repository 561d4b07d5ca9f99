//! Golden records: two preset runs through the built binary, reduced to small digests of every
//! number they wrote, so refactors and later issues are held to the same results bit for bit.
//!
//! What is digested (FNV-1a 64 over little-endian bit patterns, in file order):
//! - every row of `episodes.csv` and `evaluations.csv`, each column of the schema below read by
//!   its header name and parsed as f64 (so a change of number formatting does not matter, a
//!   change of value does); the wall-time column is left out;
//! - every tensor of the final agent (`agent-final/agent.safetensors`; before the run folder
//!   kept the best agent apart it was `agent/`), by name in sorted order, as raw bytes.
//!
//! How the expected values were derived: by running this test's own digest on the runs of the
//! code as it stood at commit 4800614 (before the architecture step of issue 9), on this
//! project's 2-core AVX-512 machine. Floating-point results depend on which SIMD kernels the CPU
//! selects (matrixmultiply and our own AVX-512 / AVX2 / generic loops), so the digests are keyed
//! by the CPU's feature set; on a CPU with another set the test checks only that two runs agree
//! and says so.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

use common::{Fnv, cpu_features};

const EPISODE_COLUMNS: &[&str] = &[
    "episode",
    "reward",
    "steps",
    "success",
    "average_reward",
    "average_steps",
    "total_steps",
    "q0",
    "epsilon",
    "mean_loss",
];
const EVALUATION_COLUMNS: &[&str] = &[
    "episode",
    "total_steps",
    "statistic",
    "mean_reward",
    "success_rate",
    "mean_steps",
];

/// (preset, seed, CPU features) → (episodes digest, evaluations digest, tensors digest).
const EXPECTED: &[(&str, u64, &str, [u64; 3])] = &[
    (
        "fast-1obj",
        3,
        "avx512f+avx2+fma",
        [0xf000d9fb8d96c3f7, 0x80ca905111a728a9, 0x19bc47930b506230],
    ),
    (
        "lesson-1obj-her",
        1,
        "avx512f+avx2+fma",
        [0x912d8cbbfe81eaa2, 0xbb90ec94e8bf34ba, 0xf37bd95a48d7c78f],
    ),
];

fn csv_digest(path: &Path, columns: &[&str]) -> u64 {
    let text = fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let index: Vec<usize> = columns
        .iter()
        .map(|c| {
            header
                .iter()
                .position(|h| h == c)
                .unwrap_or_else(|| panic!("{} has no column {c}", path.display()))
        })
        .collect();
    let mut h = Fnv::new();
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        for &i in &index {
            let v: f64 = match cells[i] {
                "true" => 1.0,
                "false" => 0.0,
                c => c
                    .parse()
                    .unwrap_or_else(|_| panic!("{c:?} is not a number")),
            };
            // NaN has many bit patterns; every NaN counts the same.
            let bits = if v.is_nan() { u64::MAX } else { v.to_bits() };
            h.bytes(&bits.to_le_bytes());
        }
    }
    h.0
}

fn tensor_digest(path: &Path) -> u64 {
    let bytes = fs::read(path).unwrap();
    let t = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let sorted: BTreeMap<String, Vec<u8>> = t
        .tensors()
        .into_iter()
        .map(|(name, view)| (name, view.data().to_vec()))
        .collect();
    let mut h = Fnv::new();
    for (name, data) in sorted {
        h.bytes(name.as_bytes());
        h.bytes(&data);
    }
    h.0
}

fn run(preset: &str, seed: u64, tag: &str) -> [u64; 3] {
    let out: PathBuf = std::env::temp_dir().join(format!(
        "pickplace-golden-{preset}-{tag}-{}",
        std::process::id()
    ));
    let _ = fs::remove_dir_all(&out);
    let o = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(["train", "--preset", preset, "--seed", &seed.to_string()])
        .args(["--holdout", "0", "--quiet", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let digests = [
        csv_digest(&out.join("episodes.csv"), EPISODE_COLUMNS),
        csv_digest(&out.join("evaluations.csv"), EVALUATION_COLUMNS),
        tensor_digest(&out.join("agent-final").join("agent.safetensors")),
    ];
    fs::remove_dir_all(&out).unwrap();
    digests
}

#[test]
fn preset_runs_keep_their_records_and_tensors() {
    let features = cpu_features();
    for &(preset, seed, cpu, expected) in EXPECTED {
        let got = run(preset, seed, "a");
        println!("{preset} seed {seed} on {features}: {got:#018x?}");
        if cpu == features {
            assert_eq!(
                got, expected,
                "{preset} seed {seed}: records or tensors changed"
            );
        } else {
            println!(
                "{preset}: no golden digest for CPU features {features:?} (recorded on {cpu}); \
                 checking run-to-run determinism only"
            );
            assert_eq!(got, run(preset, seed, "b"), "{preset}: two runs differ");
        }
    }
}

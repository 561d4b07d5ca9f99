//! cli › common: the option sets several subcommands share (the task, a start state), parsed
//! once and checked the same way everywhere, and the value parser of the library's enums.

use std::str::FromStr;

use anyhow::{Context, Result, bail};
use clap::Args;
use clap::builder::TypedValueParser as _;
use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, State, Task};
use pickplace_rl::experiment::robustness::NoiseKind;
use pickplace_rl::plan::Objective;
use pickplace_rl::report::XAxis;
use pickplace_rl::stochastic::{PolicyKind, SolverLimits};

/// `--objects N --locations M`: the task, for commands that run without a trained agent (with
/// one, the agent's task is used and these flags are refused, but for `eval --agent` of an
/// entity agent, which they move to another size: transfer).
#[derive(Args, Clone, Debug)]
pub struct TaskArgs {
    /// Number of objects N (1..=8).
    #[arg(long)]
    pub objects: Option<usize>,
    /// Number of locations M (N + 1..=250).
    #[arg(long)]
    pub locations: Option<usize>,
}

impl TaskArgs {
    /// The task the flags give, `default` filling in what is not given (`None`: both are
    /// required, and the error says so).
    pub fn task(&self, default: Option<(usize, usize)>) -> Result<Task> {
        let (n, m) = match (self.objects, self.locations, default) {
            (Some(n), Some(m), _) => (n, m),
            (n, m, Some((dn, dm))) => (n.unwrap_or(dn), m.unwrap_or(dm)),
            _ => bail!("the task is needed: give --objects N and --locations M"),
        };
        Ok(Task::new(n, m)?)
    }

    /// Refuses the flags when the task comes from somewhere else (`source`, e.g. an agent).
    pub fn refuse(&self, source: &str) -> Result<()> {
        for (flag, given) in [("--objects", self.objects), ("--locations", self.locations)] {
            if let Some(v) = given {
                bail!("{flag} {v} does not apply with {source}, whose own task is used");
            }
        }
        Ok(())
    }
}

/// `--max-transitions N`: the cap of the exact solver under noise, for the commands that use it
/// (`eval`, `plan --noise`, `sim --policy optimal`).
#[derive(Args, Clone, Debug)]
pub struct SolverArgs {
    /// The exact solver under noise: most transitions one table (one target tuple) may store,
    /// 20 bytes each (with about 250 bytes per state the table's solve needs at most 0.6 GB at
    /// (4,12) under push noise, 26 M transitions; under the mixed noise 130 M, 2.7 GB)
    /// [default: 40000000]. Beyond it there is no exact optimum: eval reports without one,
    /// plan --noise and --policy optimal refuse. Raise it only where memory allows.
    #[arg(long, value_name = "N", value_parser = count, allow_negative_numbers = true)]
    pub max_transitions: Option<u64>,
}

impl SolverArgs {
    /// The solver's caps these flags give.
    pub fn limits(&self) -> SolverLimits {
        match self.max_transitions {
            Some(n) => SolverLimits::DEFAULT.with_max_transitions(n),
            None => SolverLimits::DEFAULT,
        }
    }
}

/// `--state 1,0,2,3,3,2 | --seed S`: a start state, given as the lesson's vector or as the
/// start a reset seed draws.
#[derive(Args, Clone, Debug)]
#[group(required = true, multiple = false)]
pub struct StartArgs {
    /// The state as the lesson's vector, e.g. 1,0,2,3,3,2 for (2,6).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub state: Option<Vec<i64>>,
    /// The start this reset seed draws (the same as `pickplace env serve`'s reset).
    #[arg(long)]
    pub seed: Option<u64>,
}

impl StartArgs {
    /// The start state in `task`, checked.
    pub fn state(&self, task: Task) -> Result<State> {
        match (&self.state, self.seed) {
            (Some(v), _) => task
                .state_from_slice(v)
                .with_context(|| format!("--state {v:?}")),
            (None, Some(seed)) => {
                Ok(PickPlace::new(task, RewardKind::Shaped, Encoding::Raw).reset(Some(seed)))
            }
            (None, None) => unreachable!("clap requires --state or --seed"),
        }
    }
}

/// A library enum the CLI takes by name (the library holds no clap derives): its names in
/// order, each parsed by its `FromStr`.
pub trait Choice: FromStr + Clone + Send + Sync + 'static {
    /// Every name, as `--help` lists them.
    const NAMES: &'static [&'static str];
}

impl Choice for RewardKind {
    const NAMES: &'static [&'static str] = &RewardKind::NAMES;
}

impl Choice for Objective {
    const NAMES: &'static [&'static str] = &Objective::NAMES;
}

impl Choice for PolicyKind {
    const NAMES: &'static [&'static str] = &["open-loop", "replan", "optimal"];
}

impl Choice for XAxis {
    const NAMES: &'static [&'static str] = &XAxis::NAMES;
}

impl Choice for NoiseKind {
    const NAMES: &'static [&'static str] = &["grasp", "slip", "move", "push", "sensor"];
}

/// The value parser of a [`Choice`]: clap lists its names in `--help` and refuses others.
pub fn choice<T: Choice>() -> impl clap::builder::TypedValueParser<Value = T> {
    clap::builder::PossibleValuesParser::new(T::NAMES).map(|name| {
        name.parse::<T>()
            .unwrap_or_else(|_| unreachable!("{name:?} is one of the names the type parses"))
    })
}

/// Refuses an output file whose folder does not exist (bad input, exit 2): a typo in a path
/// should not quietly create folders (run folders are created; `--out FILE`, `--gif` and
/// `--trajectories` are not).
pub fn existing_folder(flag: &str, out: &std::path::Path) -> Result<()> {
    match out.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(folder) if !folder.is_dir() => bail!(
            "{flag} {}: the folder {} does not exist; create it first",
            out.display(),
            folder.display()
        ),
        _ => Ok(()),
    }
}

/// The value parser of a count flag (`--max-transitions`, `--best-return-states`): a whole
/// number of at least 1, digits with optional `_` separators (`30_000_000`); anything else is
/// refused naming the value (clap adds the flag; exit 2).
pub fn count(text: &str) -> std::result::Result<u64, String> {
    let digits: String = text.chars().filter(|&c| c != '_').collect();
    let expected = "expected a whole number of at least 1 (digits, `_` allowed: 30_000_000)";
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!("{expected}, got {text:?}"));
    }
    match digits.parse::<u64>() {
        Ok(0) => Err(format!("{expected}, got 0")),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("{expected} and at most {}, got {text}", u64::MAX)),
    }
}

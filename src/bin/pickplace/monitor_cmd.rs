//! cli › monitor: `pickplace monitor RUN_DIR [RUN_DIR ...]` — finished runs in the training
//! monitor's page, side by side, served on 127.0.0.1 until interrupted.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use pickplace_rl::monitor::{Monitor, MonitorOptions, read_runs};

#[derive(Args)]
pub struct MonitorArgs {
    /// Run folders (as `pickplace train` writes them), shown side by side.
    #[arg(required = true, value_name = "RUN_DIR")]
    runs: Vec<PathBuf>,
    /// Port on 127.0.0.1 (0: a free one).
    #[arg(long, default_value_t = 0)]
    port: u16,
}

pub fn run(args: MonitorArgs) -> Result<()> {
    let runs = read_runs(&args.runs)?;
    let monitor = Monitor::start(MonitorOptions {
        port: args.port,
        ..Default::default()
    })?;
    for run in &runs {
        run.replay(&monitor.add_run(&run.name));
    }
    let mut out = std::io::stdout();
    writeln!(out, "monitor: {} (Ctrl-C to stop)", monitor.url())?;
    out.flush()?;
    // The server thread answers until the process is interrupted.
    loop {
        std::thread::park();
    }
}

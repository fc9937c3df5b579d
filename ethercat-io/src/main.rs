//! `ethercat-io`: the real rig's I/O. The one process that owns the NIC: it runs the EtherCAT
//! MainDevice on the interface of `deployment.io = "ethercat:IFACE"`, checks the segment
//! against `[ethercat]` before any output is written, brings it to OP and takes rig-sim's
//! place towards the loop processes: `rig/hw/raw` (registers stamped with the grid instant
//! they were exchanged at, + event), `rig/hw/dac` and `rig/hw/latch` (+ events) answered by
//! exchanges at once, heartbeats, and the bus status on `rig/hw/bus` at 10 Hz.
//!
//! Must not run beside rig-sim (one owner of the registers), must not convert to SI (the loop
//! processes do, with `IoScaling` from the same configuration), must not decide anything about
//! the rig (no controller, no mode), and must not log or allocate inside an exchange.
//!
//! ```text
//! ethercat-io --config rig.toml [--priority N] [--cpu N]
//! ```

use anyhow::Result;
use clap::Parser;
use flexdamp_runtime::process::{CommonArgs, ProcessContext};

#[derive(Parser)]
#[command(about = "The real rig's EtherCAT I/O, in rig-sim's place")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let ctx = ProcessContext::start("ethercat-io", args.common.config.as_deref())?;
    let iface = ethercat_io::bridge::interface(&ctx)?;
    ethercat_io::bridge::check_alone(&ctx)?;
    // Before the TX/RX thread starts, so that it runs at the bridge's priority too.
    ctx.enter_realtime_from(&args.common);
    let bus = ethercat_io::bridge::bring_up(&ctx, &iface)?;
    ethercat_io::bridge::run(&ctx, bus)?;
    Ok(())
}

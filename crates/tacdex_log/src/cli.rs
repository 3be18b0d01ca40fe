//! The `tacdex-log` command line (clap). [`main_with_args`] is shared by the binary and by
//! the Python entry point (`tacdex_core._native.log_main`), so both run the same code.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use clap::{Parser, Subcommand};

use paxini_protocol::emulator::{self, EmulatorConfig, Faults};
use crate::error::{LogError, Result};
use crate::foxglove::SceneOptions;
use paxini_protocol::hand::{HandWiring, Profile};
use crate::mcapfile;
use crate::record::{self, RecordConfig};
use crate::recorder::RecorderOptions;

#[derive(Parser, Debug)]
#[command(name = "tacdex-log", version, about = "Record PaXini tactile sensors to MCAP, emulate them on a pty, inspect and recover logs")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Record one or more sensor ports to an MCAP file; prints a JSON summary at the end.
    Record {
        /// Hand description (TOML): sensor names and the optional [driver] table.
        #[arg(long)]
        hand: PathBuf,
        /// Serial port (repeat for several; order = [driver] ports order).
        #[arg(long = "port", required = true)]
        ports: Vec<String>,
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many seconds (default: until SIGINT/SIGTERM).
        #[arg(long)]
        duration: Option<f64>,
        /// Close a chunk (and flush it to the OS) at least this often.
        #[arg(long, default_value_t = 500)]
        chunk_ms: u64,
        /// Start a new file after this many MB.
        #[arg(long)]
        split_mb: Option<f64>,
        /// Start a new file after this many seconds.
        #[arg(long)]
        split_s: Option<f64>,
        /// Episode metadata, key=value (repeatable).
        #[arg(long = "meta")]
        meta: Vec<String>,
        /// GEN3: requests per second per port.
        #[arg(long, default_value_t = 100.0)]
        poll_hz: f64,
        /// Also write the taxels as a Foxglove 3D scene (/foxglove/taxels), the hand's link
        /// frames (/foxglove/transforms) and the net force (/foxglove/net_force); needs the
        /// hand's URDF (docs/foxglove.md).
        #[arg(long)]
        foxglove_scene: bool,
        /// Scenes per second, at most (with --foxglove-scene).
        #[arg(long, default_value_t = 30.0, requires = "foxglove_scene")]
        scene_hz: f64,
        /// Normal force at the top of the scene's colour map, in N (or raw/divisor when the
        /// description gives no newtons_per_count); default 100 counts' worth.
        #[arg(long, requires = "foxglove_scene")]
        scene_full_scale: Option<f64>,
    },
    /// Emulate a sensor on a pseudo-terminal linked at PATH; prints a JSON summary.
    Emulate {
        #[arg(long, default_value = "gen2")]
        profile: String,
        #[arg(long)]
        link: PathBuf,
        #[arg(long, default_value_t = 30.0)]
        rate: f64,
        #[arg(long)]
        frames: u64,
        /// Comma-separated kind=probability: garbage, flip, truncate, status, pause, disconnect.
        #[arg(long, default_value = "")]
        faults: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also disconnect after this frame (repeatable; deterministic tests).
        #[arg(long = "disconnect-at")]
        disconnect_at: Vec<u64>,
        /// Seconds to wait for a reader (at start and after each disconnect), and for a
        /// reader that stopped reading to drain the pty.
        #[arg(long, default_value_t = 30.0)]
        reader_timeout: f64,
        /// Write "frame mono_ns" per frame (time its last byte was written).
        #[arg(long)]
        timing: Option<PathBuf>,
        /// GEN3: taxels per module.
        #[arg(long, default_value_t = 15)]
        taxels: u16,
    },
    /// Channels, counts, duration, rates and gaps of an MCAP file (JSON); a damaged or
    /// unfinished file is read as far as it can be, with its problems listed.
    Info { file: PathBuf },
    /// Rebuild a valid, indexed MCAP file from a damaged or unfinished one: bad chunks and
    /// records are skipped (CRCs checked) and listed; every intact message is kept.
    Recover { input: PathBuf, output: PathBuf },
}

fn run(cli: Cli) -> Result<String> {
    let mut log = |s: &str| eprintln!("{s}");
    let json = |v: &dyn erased::Ser| v.to_json();
    match cli.cmd {
        Cmd::Record {
            hand,
            ports,
            out,
            duration,
            chunk_ms,
            split_mb,
            split_s,
            meta,
            poll_hz,
            foxglove_scene,
            scene_hz,
            scene_full_scale,
        } => {
            let (hand, scene) = if foxglove_scene {
                let (wiring, mut scene) = wiring_and_scene(&hand)?;
                scene.rate_hz = scene_hz;
                scene.full_scale = scene_full_scale;
                (wiring, Some(scene))
            } else {
                (HandWiring::from_path(&hand)?, None)
            };
            let mut metadata = BTreeMap::new();
            for kv in meta {
                let (k, v) = kv.split_once('=').ok_or_else(|| LogError::Config(format!("--meta '{kv}': expected key=value")))?;
                metadata.insert(k.to_string(), v.to_string());
            }
            let cfg = RecordConfig {
                hand,
                ports,
                out,
                duration,
                recorder: RecorderOptions {
                    chunk_ms: chunk_ms.max(1),
                    split_bytes: split_mb.map(|m| (m * 1e6) as u64),
                    split_seconds: split_s,
                    foxglove_scene: scene,
                    ..Default::default()
                },
                metadata,
                gen3_poll_hz: poll_hz,
            };
            let s = record::record(&cfg, &mut log)?;
            Ok(json(&s))
        }
        Cmd::Emulate { profile, link, rate, frames, faults, seed, disconnect_at, reader_timeout, timing, taxels } => {
            let cfg = EmulatorConfig {
                profile: Profile::parse(&profile)?,
                link,
                rate_hz: rate,
                frames,
                faults: Faults::parse(&faults)?,
                seed,
                disconnect_at,
                reader_timeout: Duration::from_secs_f64(reader_timeout.max(0.0)),
                timing,
                gen3_taxels: taxels,
            };
            // SIGINT/SIGTERM end the run with a summary and a complete timing file.
            let guard = record::SignalGuard::install();
            let s = emulator::run_until(&cfg, &mut log, &|| guard.stopped())?;
            Ok(json(&s))
        }
        Cmd::Info { file } => {
            let i = mcapfile::info(&file)?;
            if !i.problems.is_empty() {
                log(&format!(
                    "tacdex-log: {} is damaged or unfinished ({} problems, listed under \"problems\"); `tacdex-log recover {} OUT` rebuilds a clean copy",
                    file.display(),
                    i.problems.len(),
                    file.display()
                ));
            }
            Ok(json(&i))
        }
        Cmd::Recover { input, output } => {
            let s = mcapfile::recover(&input, &output)?;
            if !s.problems.is_empty() {
                log(&format!("tacdex-log: recovered {} messages; dropped: {}", s.messages, s.problems.join("; ")));
            }
            Ok(json(&s))
        }
    }
}

/// The wiring and a scene of one parse of the description: the scene needs the whole
/// hand (its URDF and FK) where recording alone needs only the sensor names.
fn wiring_and_scene(path: &Path) -> Result<(HandWiring, SceneOptions)> {
    let hand = tactile_core::Hand::from_description_path(path, None)
        .map_err(|e| LogError::Config(format!("--foxglove-scene draws the taxels from the hand's URDF: {e}")))?;
    let wiring = HandWiring::from_description(hand.description())
        .map_err(|e| LogError::Config(format!("{}: {e}", path.display())))?;
    Ok((wiring, SceneOptions::new(Arc::new(hand))))
}

mod erased {
    pub trait Ser {
        fn to_json(&self) -> String;
    }
    impl<T: serde::Serialize> Ser for T {
        fn to_json(&self) -> String {
            serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
        }
    }
}

/// Run the CLI on `args` (args[0] is the program name). Prints the JSON result on stdout,
/// errors on stderr; returns the exit code.
pub fn main_with_args(args: Vec<String>) -> i32 {
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    match run(cli) {
        Ok(out) => {
            use std::io::Write;
            let mut so = std::io::stdout();
            let _ = writeln!(so, "{out}");
            let _ = so.flush();
            0
        }
        Err(e) => {
            eprintln!("tacdex-log: error: {e}");
            1
        }
    }
}

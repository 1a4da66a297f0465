//! The deployed binaries as child processes, each with its log file: how `tdp eval` and
//! `tdp replay` run the real node set (the same executables a lab runs, found next to
//! this one).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

/// A node process with its log file.
pub struct NodeProcess {
    name: &'static str,
    child: Child,
    log: PathBuf,
    /// A recorder: stopped after the nodes, so that it has what they sent until the end.
    recorder: bool,
}

/// The nodes of one episode; stopped (SIGINT, then SIGKILL) when dropped.
pub struct Nodes(pub Vec<NodeProcess>);

impl Nodes {
    /// Starts the node binary `name` (next to this executable), logging to dir/NAME.log.
    pub fn spawn(
        &mut self,
        name: &'static str,
        args: &[String],
        dir: &Path,
        domain: u16,
    ) -> anyhow::Result<()> {
        self.start(name, name, args, dir, domain, false)
    }

    /// Starts `tdp bag record ARGS` as `label` (dir/LABEL.log); it is stopped last.
    pub fn spawn_recorder(
        &mut self,
        label: &'static str,
        args: &[String],
        dir: &Path,
        domain: u16,
    ) -> anyhow::Result<()> {
        let args: Vec<String> = ["bag", "record"]
            .iter()
            .map(|s| s.to_string())
            .chain(args.iter().cloned())
            .collect();
        self.start(label, "tdp", &args, dir, domain, true)
    }

    fn start(
        &mut self,
        name: &'static str,
        binary: &str,
        args: &[String],
        dir: &Path,
        domain: u16,
        recorder: bool,
    ) -> anyhow::Result<()> {
        let exe = std::env::current_exe()?.with_file_name(binary);
        if !exe.exists() {
            bail!(
                "{} not found: build the nodes (cargo build --release)",
                exe.display()
            );
        }
        let log = dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log)?;
        let child = Command::new(&exe)
            .args(args)
            .env("ROS_DOMAIN_ID", domain.to_string())
            .stdin(Stdio::null())
            .stdout(file.try_clone()?)
            .stderr(file)
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        self.0.push(NodeProcess {
            name,
            child,
            log,
            recorder,
        });
        Ok(())
    }

    /// The first node that has exited, with its status and log.
    pub fn died(&mut self) -> Option<String> {
        for n in &mut self.0 {
            if let Ok(Some(status)) = n.child.try_wait() {
                return Some(format!(
                    "{} exited ({status}) during the episode; its log: {}\n{}",
                    n.name,
                    n.log.display(),
                    log_tail(&n.log, 15)
                ));
            }
        }
        None
    }

    /// SIGINT to every node, newest first, then to the recorders (so that they have
    /// what the nodes sent until they stopped); SIGKILL after `grace`.
    /// Returns the nodes that had to be killed or did not exit cleanly.
    pub fn stop(&mut self, grace: Duration) -> Vec<String> {
        let mut bad = Vec::new();
        let (recorder, nodes): (Vec<NodeProcess>, Vec<NodeProcess>) = std::mem::take(&mut self.0)
            .into_iter()
            .partition(|n| n.recorder);
        for mut group in [nodes, recorder] {
            for n in group.iter().rev() {
                // SAFETY: kill(2) on our own child's pid.
                unsafe { libc::kill(n.child.id() as i32, libc::SIGINT) };
            }
            let deadline = Instant::now() + grace;
            for n in group.iter_mut().rev() {
                loop {
                    match n.child.try_wait() {
                        Ok(Some(s)) => {
                            if !s.success() {
                                bad.push(format!("{} exited with {s} after SIGINT", n.name));
                            }
                            break;
                        }
                        Ok(None) if Instant::now() < deadline => {
                            std::thread::sleep(Duration::from_millis(50))
                        }
                        _ => {
                            let _ = n.child.kill();
                            let _ = n.child.wait();
                            bad.push(format!("{} did not stop on SIGINT: killed", n.name));
                            break;
                        }
                    }
                }
            }
        }
        bad
    }
}

impl Drop for Nodes {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(5));
    }
}

fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

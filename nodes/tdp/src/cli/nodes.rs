//! The deployed binaries as child processes, each with its log file: how `tdp eval` and
//! `tdp replay` run the real node set (the same executables a lab runs, found next to
//! this one).

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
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
#[derive(Default)]
pub struct Nodes {
    running: Vec<NodeProcess>,
    /// Commands a node runs under (`nsenter -t PID -n`, `taskset -c 1`), by node name.
    prefixes: BTreeMap<String, Vec<String>>,
}

/// `NODE=COMMAND`: run NODE (one of `nodes`) under COMMAND, e.g.
/// `tdp_policy=nsenter -t 4242 -n` or `franka_sim=taskset -c 1`.
pub fn parse_prefix(text: &str, nodes: &[&str]) -> anyhow::Result<(String, Vec<String>)> {
    let Some((node, command)) = text.split_once('=') else {
        bail!("--node-prefix {text}: expected NODE=COMMAND, e.g. tdp_policy='taskset -c 1'");
    };
    if !nodes.contains(&node) {
        bail!(
            "--node-prefix {text}: no node {node:?} here (the nodes are {})",
            nodes.join(", ")
        );
    }
    let words: Vec<String> = command.split_whitespace().map(str::to_string).collect();
    if words.is_empty() {
        bail!("--node-prefix {text}: the command is empty");
    }
    Ok((node.to_string(), words))
}

impl Nodes {
    /// Nodes started under the given prefixes (see [`parse_prefix`]).
    pub fn with_prefixes(prefixes: impl IntoIterator<Item = (String, Vec<String>)>) -> Self {
        Self {
            running: Vec::new(),
            prefixes: prefixes.into_iter().collect(),
        }
    }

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
        let mut command = match self.prefixes.get(name) {
            Some(prefix) => {
                let mut c = Command::new(&prefix[0]);
                c.args(&prefix[1..]).arg(&exe);
                c
            }
            None => Command::new(&exe),
        };
        // The nodes go when this process goes, however it ends: a signal that kills it
        // skips Drop, and nodes left behind would keep a twin and a policy running.
        // SAFETY: pre_exec runs between fork and exec; prctl is async-signal-safe.
        unsafe {
            command.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) == -1 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = command
            .args(args)
            .env("ROS_DOMAIN_ID", domain.to_string())
            .stdin(Stdio::null())
            .stdout(file.try_clone()?)
            .stderr(file)
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        self.running.push(NodeProcess {
            name,
            child,
            log,
            recorder,
        });
        Ok(())
    }

    /// The first node that has exited, with its status and log.
    pub fn died(&mut self) -> Option<String> {
        for n in &mut self.running {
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
        let (recorder, nodes): (Vec<NodeProcess>, Vec<NodeProcess>) =
            std::mem::take(&mut self.running)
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

//! "Other hosts" for cross-process tests: network namespaces of their own inside the
//! test's private one (made with `unshare`, entered with `nsenter`; the test runs as root
//! inside netns-run), and the `ip` / `tc` calls that link them.

use std::path::Path;
use std::process::{Child, Command};
use std::time::Duration;

/// Runs `program args`, failing the test with its stderr.
pub fn run(program: &str, args: &[&str]) {
    let out = Command::new(program)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{program} does not run: {e}"));
    assert!(
        out.status.success(),
        "{program} {}: {} (this test needs root inside a private network namespace: run it under netns-run)",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn ip(args: &[&str]) {
    run("ip", args);
}

/// A network namespace held open by a sleeping process; gone when dropped.
pub struct Host {
    holder: Child,
}

impl Host {
    pub fn new() -> Self {
        let holder = Command::new("unshare")
            .args(["--net", "sleep", "1200"])
            .spawn()
            .expect("unshare runs");
        // unshare has to have made the namespace before anyone enters it.
        std::thread::sleep(Duration::from_millis(300));
        Self { holder }
    }

    pub fn pid(&self) -> String {
        self.holder.id().to_string()
    }

    /// Links the namespace to ours: a veth pair, `inside` moved in with `address` (CIDR),
    /// up with loopback and a multicast route (DDS discovery).
    pub fn link(&self, outside: &str, inside: &str, address: &str) {
        let _ = Command::new("ip").args(["link", "del", outside]).output();
        ip(&[
            "link", "add", outside, "type", "veth", "peer", "name", inside,
        ]);
        ip(&["link", "set", inside, "netns", &self.pid()]);
        let setup = format!(
            "ip link set lo up && ip addr add {address} dev {inside} && \
             ip link set {inside} up multicast on && ip route add 224.0.0.0/4 dev {inside}"
        );
        let status = Command::new("nsenter")
            .args(["-t", &self.pid(), "-n", "sh", "-c", &setup])
            .status()
            .unwrap();
        assert!(
            status.success(),
            "setting up {inside} in namespace {}",
            self.pid()
        );
    }

    /// `program` run in this namespace.
    pub fn command(&self, program: &Path) -> Command {
        let mut c = Command::new("nsenter");
        c.args(["-t", &self.pid(), "-n"]).arg(program);
        c
    }

    /// The command prefix that runs a program in this namespace.
    pub fn prefix(&self) -> String {
        format!("nsenter -t {} -n", self.pid())
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        let _ = self.holder.kill();
        let _ = self.holder.wait();
    }
}

//! Hosts apart on one machine, for the tests that put services on separate network stacks: each
//! host a Linux network namespace, joined by a veth pair to a bridge (a LAN). The bridges live
//! in a namespace of their own, the wire: bridged traffic in this machine's own namespace would
//! pass its firewall's forwarding rules (docker's drop everything not its own). The addresses
//! are of one private /24, 10.232.X.0/24 for an X that no address or route of this machine
//! uses, a /26 per LAN; they exist only in these namespaces and on the link that joins this
//! process's own namespace to a LAN. Everything made is removed when the `Net` is dropped,
//! processes still running in it killed first.

use std::ffi::OsStr;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The /16 the test networks' /24 is taken from.
pub const NET: &str = "10.232";

/// LANs of a net: each a /26 of its /24.
const MAX_LANS: usize = 4;

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("`ip`: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}`: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

fn ip_output(args: &[&str]) -> String {
    Command::new("ip")
        .args(args)
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default()
}

/// One host: a namespace with an address on each of its LANs.
#[derive(Clone, Debug)]
pub struct Host {
    pub name: String,
    pub ns: String,
    /// Its address on each LAN it is on, in the order the LANs were given.
    pub addrs: Vec<String>,
    /// Its links' ends in the wire namespace.
    links: Vec<String>,
    wire: String,
}

impl Host {
    /// `program` run in this host's namespace.
    pub fn command(&self, program: impl AsRef<OsStr>) -> Command {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.ns]).arg(program);
        cmd
    }

    /// Cuts the host off its LANs (its links down at the wire), or joins it again.
    pub fn set_linked(&self, up: bool) {
        for link in &self.links {
            let state = if up { "up" } else { "down" };
            ip(&["-n", &self.wire, "link", "set", link, state]).unwrap();
        }
    }
}

/// A test network: LANs, hosts on them, and removal of it all on drop.
pub struct Net {
    tag: String,
    /// `10.232.X`.
    prefix: String,
    wire: String,
    namespaces: Vec<String>,
    /// This process's own end of its link to a LAN, if it has one.
    root_link: Option<String>,
    links: usize,
    /// The next host number on each LAN.
    next: [u8; MAX_LANS],
}

static NETS: AtomicUsize = AtomicUsize::new(0);

impl Net {
    /// A wire with `lans` LANs, or why none can be made here (not root, no `ip`, a refusal).
    pub fn new(lans: usize) -> Result<Net, String> {
        assert!((1..=MAX_LANS).contains(&lans));
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: network namespaces need root".into());
        }
        if Command::new("ip").arg("-V").output().is_err() {
            return Err("no `ip` command (iproute2)".into());
        }
        let tag = format!(
            "{}{}",
            std::process::id() % 10_000,
            NETS.fetch_add(1, Ordering::Relaxed)
        );
        let used = ip_output(&["-4", "-o", "addr"]) + &ip_output(&["-4", "route"]);
        let start = 1 + std::process::id() as usize % 200;
        let x = (start..255)
            .chain(1..start)
            .find(|x| !used.contains(&format!("{NET}.{x}.")))
            .ok_or("every 10.232.X.0/24 is in use here")?;
        let mut net = Net {
            prefix: format!("{NET}.{x}"),
            wire: format!("skidsim-{tag}-wire"),
            tag,
            namespaces: vec![],
            root_link: None,
            links: 0,
            next: [10; MAX_LANS],
        };
        ip(&["netns", "add", &net.wire])?;
        net.namespaces.push(net.wire.clone());
        for lan in 0..lans {
            let bridge = format!("lan{lan}");
            ip(&["-n", &net.wire, "link", "add", &bridge, "type", "bridge"])?;
            ip(&["-n", &net.wire, "link", "set", &bridge, "up"])?;
        }
        Ok(net)
    }

    /// `10.232.X.<64 lan + n>`.
    fn address(&self, lan: usize, n: u8) -> String {
        format!("{}.{}", self.prefix, 64 * lan as u32 + u32::from(n))
    }

    /// A veth pair from the wire's bridge `lan` to `ns` (named `inside` there), with `addr`.
    fn link(&mut self, ns: Option<&str>, inside: &str, lan: usize, addr: &str) -> String {
        let outside = format!("h{}n{}", self.tag, self.links);
        self.links += 1;
        let w = self.wire.clone();
        match ns {
            Some(ns) => {
                ip(&[
                    "-n", &w, "link", "add", &outside, "type", "veth", "peer", "name", inside,
                    "netns", ns,
                ])
                .unwrap();
                ip(&[
                    "-n",
                    ns,
                    "addr",
                    "add",
                    &format!("{addr}/26"),
                    "dev",
                    inside,
                ])
                .unwrap();
                ip(&["-n", ns, "link", "set", inside, "up"]).unwrap();
            }
            // This process's own namespace: the pair is made here and one end moved to the wire.
            None => {
                ip(&[
                    "link", "add", inside, "type", "veth", "peer", "name", &outside, "netns", &w,
                ])
                .unwrap();
                ip(&["addr", "add", &format!("{addr}/26"), "dev", inside]).unwrap();
                ip(&["link", "set", inside, "up"]).unwrap();
            }
        }
        ip(&[
            "-n",
            &w,
            "link",
            "set",
            &outside,
            "master",
            &format!("lan{lan}"),
        ])
        .unwrap();
        ip(&["-n", &w, "link", "set", &outside, "up"]).unwrap();
        outside
    }

    /// A new host on these LANs (one address on each).
    pub fn host(&mut self, name: &str, lans: &[usize]) -> Host {
        let ns = format!("skidsim-{}-{name}", self.tag);
        ip(&["netns", "add", &ns]).unwrap();
        self.namespaces.push(ns.clone());
        ip(&["-n", &ns, "link", "set", "lo", "up"]).unwrap();
        let mut host = Host {
            name: name.to_string(),
            ns: ns.clone(),
            addrs: vec![],
            links: vec![],
            wire: self.wire.clone(),
        };
        for (i, &lan) in lans.iter().enumerate() {
            self.next[lan] += 1;
            let addr = self.address(lan, self.next[lan]);
            let link = self.link(Some(&ns), &format!("eth{i}"), lan, &addr);
            host.addrs.push(addr);
            host.links.push(link);
        }
        host
    }

    /// Joins this process's own namespace to LAN `lan`; returns its address there.
    pub fn join_here(&mut self, lan: usize) -> String {
        assert!(self.root_link.is_none(), "joined already");
        let addr = self.address(lan, 1);
        let inside = format!("skw{}", self.tag);
        self.link(None, &inside, lan, &addr);
        self.root_link = Some(inside);
        addr
    }

    /// The namespaces made, for messages.
    pub fn describe(&self) -> String {
        format!(
            "{}.0/24, namespaces {}",
            self.prefix,
            self.namespaces.join(", ")
        )
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for ns in self.namespaces.iter().rev() {
            for pid in ip_output(&["netns", "pids", ns]).split_whitespace() {
                if let Ok(pid) = pid.parse::<i32>() {
                    // SAFETY: kill has no memory preconditions.
                    unsafe { libc::kill(pid, libc::SIGKILL) };
                }
            }
            let _ = ip(&["netns", "del", ns]);
        }
        if let Some(link) = &self.root_link {
            let _ = ip(&["link", "del", link]);
        }
    }
}

/// A net for a test, or `None` with a message saying why there is none, so the test can stop
/// without pretending it passed; in CI (`CI` set, where the tests run as root) no net is a
/// failure.
pub fn net_or_skip(test: &str, lans: usize) -> Option<Net> {
    match Net::new(lans) {
        Ok(net) => Some(net),
        Err(why) if std::env::var_os("CI").is_some() => {
            panic!("{test}: network namespaces are needed in CI: {why}")
        }
        Err(why) => {
            // Past the test harness's capture, which hides what a passing test prints.
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "SKIPPED, NOT PASSED: {test}: no network namespaces here ({why})"
            );
            None
        }
    }
}

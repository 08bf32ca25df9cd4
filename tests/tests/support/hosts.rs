//! Hosts for the tests of runs across machines, made on this one: each test host is a network namespace (its
//! own interfaces and addresses) and a mount namespace with its own `/dev/shm` and iceoryx2 directory, so its
//! processes share memory with each other and with no other host, as on separate machines. The learner host
//! holds a bridge; every other host has a veth link to it, which a test can take down and up (a cut).

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

use pipeline_tests::{Proc, workspace_binary};

fn run(program: &str, args: &[&str]) {
    let out = Command::new(program)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {program} (iproute2, util-linux): {e}"));
    assert!(
        out.status.success(),
        "`{program} {}` failed ({}): the test hosts are network and mount namespaces, which need root or \
         CAP_SYS_ADMIN",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
}

/// One test host.
pub struct Host {
    pub name: String,
    pub address: String,
    netns: String,
    mount_ns: PathBuf,
    /// The learner host's end of this host's link (none for the learner host itself).
    link: Option<String>,
}

impl Host {
    /// `program` to be run on this host.
    pub fn command(&self, program: impl AsRef<OsStr>) -> Command {
        let mut c = Command::new("nsenter");
        c.arg(format!("--mount={}", self.mount_ns.display()))
            .arg(format!("--net=/run/netns/{}", self.netns))
            .arg(program);
        c
    }

    /// Takes the host's link down (true) or up.
    pub fn cut(&self, down: bool, network: &Network) {
        let link = self.link.as_deref().expect("the learner host has no link of its own");
        run("ip", &["-n", &network.hosts[0].netns, "link", "set", link, if down { "down" } else { "up" }]);
    }
}

/// A learner host and `sim_hosts` others, linked through a bridge on the learner host; removed when dropped.
pub struct Network {
    pub hosts: Vec<Host>,
    mount_dir: PathBuf,
}

impl Network {
    /// The learner host and one host per name of `others`, each with its link to the learner host.
    pub fn create(tag: &str, others: &[&str]) -> Self {
        let id = std::process::id() % 100_000;
        let mount_dir = PathBuf::from(format!("/run/mnv-hosts-{tag}-{id}"));
        std::fs::create_dir_all(&mount_dir).expect("create the mount-namespace directory under /run");
        let dir = mount_dir.to_str().expect("utf-8").to_string();
        // Persistent mount namespaces must be bound in a private mount.
        run("mount", &["--bind", &dir, &dir]);
        run("mount", &["--make-private", &dir]);
        let mut network = Self {
            hosts: Vec::new(),
            mount_dir,
        };
        for i in 0..=others.len() {
            let netns = format!("mnv{tag}{id}h{i}");
            let mount_ns = network.mount_dir.join(format!("h{i}"));
            run("ip", &["netns", "add", &netns]);
            std::fs::File::create(&mount_ns).expect("create the mount namespace's file");
            run(
                "unshare",
                &[
                    &format!("--mount={}", mount_ns.display()),
                    "--propagation",
                    "private",
                    "sh",
                    "-c",
                    "mount -t tmpfs none /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs none /tmp/iceoryx2",
                ],
            );
            run("ip", &["-n", &netns, "link", "set", "lo", "up"]);
            let address = format!("10.77.{}.{}", id % 200, i + 1);
            let mut link = None;
            if i == 0 {
                run("ip", &["-n", &netns, "link", "add", "br0", "type", "bridge"]);
                run("ip", &["-n", &netns, "addr", "add", &format!("{address}/24"), "dev", "br0"]);
                run("ip", &["-n", &netns, "link", "set", "br0", "up"]);
            } else {
                let hub = &network.hosts[0].netns;
                let end = format!("to{i}");
                run(
                    "ip",
                    &["link", "add", &end, "netns", hub, "type", "veth", "peer", "name", "eth0", "netns", &netns],
                );
                run("ip", &["-n", hub, "link", "set", &end, "master", "br0"]);
                run("ip", &["-n", hub, "link", "set", &end, "up"]);
                run("ip", &["-n", &netns, "addr", "add", &format!("{address}/24"), "dev", "eth0"]);
                run("ip", &["-n", &netns, "link", "set", "eth0", "up"]);
                link = Some(end);
            }
            network.hosts.push(Host {
                name: if i == 0 { "learner".into() } else { others[i - 1].into() },
                address,
                netns,
                mount_ns,
                link,
            });
        }
        network
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        for host in &self.hosts {
            let _ = Command::new("umount").arg(&host.mount_ns).status();
            let _ = std::fs::remove_file(&host.mount_ns);
            let _ = Command::new("ip").args(["netns", "delete", &host.netns]).status();
        }
        let _ = Command::new("umount").arg(&self.mount_dir).status();
        let _ = std::fs::remove_dir(&self.mount_dir);
    }
}

/// `program` of the workspace on `host`, named `name@host` in reports.
pub fn spawn(host: &Host, name: &str, program: &str, args: &[String]) -> Proc {
    let mut command = host.command(workspace_binary(program));
    command.args(args);
    Proc::spawn_command(&format!("{name}@{}", host.name), command)
}

/// The gateway of `host` on its `side` of `run`.
pub fn gateway(host: &Host, side: &str, run: &str, config: &[String]) -> Proc {
    let mut args = vec!["--side".into(), side.into(), "--host".into(), host.name.clone(), "--run".into(), run.into()];
    args.extend_from_slice(config);
    spawn(host, "gateway", "gateway-proc", &args)
}

/// `--print-actor-args` of the run's config.
pub fn actor_args(config: &[String]) -> Vec<String> {
    let out = Command::new(workspace_binary("learner-proc"))
        .arg("train")
        .args(config)
        .arg("--print-actor-args")
        .output()
        .expect("learner-proc --print-actor-args");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().split_whitespace().map(String::from).collect()
}

/// A stats file of a process.
pub fn read<T: serde::de::DeserializeOwned>(path: &Path) -> T {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}\n{text}", path.display()))
}

/// A certificate authority and one certificate signed by it for `address` (an IP address, as zenoh checks the
/// learner host's name against its endpoint), made with the openssl command in `dir`: the gateway's
/// `tls_root_ca`, `tls_certificate` and `tls_private_key`. Every test host reads the same files (they share the
/// file system), so the one certificate serves the learner host and, for mutual TLS, every other host.
pub fn tls_files(dir: &Path, address: &str) -> [PathBuf; 3] {
    let [ca, ca_key, certificate, key, request, extensions] =
        ["ca.pem", "ca.key", "host.pem", "host.key", "host.csr", "host.ext"].map(|f| dir.join(f));
    std::fs::write(
        &extensions,
        format!(
            "subjectAltName=IP:{address}\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n\
             extendedKeyUsage=serverAuth,clientAuth\n"
        ),
    )
    .unwrap();
    let [ca_s, ca_key_s, certificate_s, key_s, request_s, extensions_s] =
        [&ca, &ca_key, &certificate, &key, &request, &extensions].map(|p| p.to_str().expect("utf-8").to_string());
    let openssl = |args: &[&str]| {
        let out = Command::new("openssl").args(args).output().expect("cannot run openssl (the TLS files)");
        assert!(out.status.success(), "openssl {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    };
    let new_key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout"];
    let authority = [ca_key_s.as_str(), "-out", &ca_s, "-days", "2", "-subj", "/CN=test-ca"];
    openssl(&[&["req", "-x509"], &new_key[..], &authority].concat());
    openssl(&[&["req"], &new_key[..], &[&key_s, "-out", &request_s, "-subj", "/CN=learner"]].concat());
    openssl(&[
        "x509", "-req", "-in", &request_s, "-CA", &ca_s, "-CAkey", &ca_key_s, "-CAcreateserial", "-out", &certificate_s,
        "-days", "2", "-extfile", &extensions_s,
    ]);
    [ca, certificate, key]
}

//! The files in `systemd/`, checked by systemd's own tools: `systemd-analyze verify` and
//! `security --offline=true` on the service and its real-time drop-in, systemd-networkd
//! itself on the `.netdev`/`.network` files, `systemd-sysusers` and `systemd-tmpfiles` on
//! their entries.
//!
//! The tests need systemd's tools (the `systemd` package), `unshare` (util-linux) and root:
//! `verify` checks that `/usr/local/bin/frictiond` exists, so it runs in a private mount
//! namespace where a folder holding the freshly built binary is mounted on `/usr/local/bin`,
//! and systemd-networkd runs in a private mount and network namespace where a folder holding
//! our files is mounted on `/etc/systemd/network`. Nothing on the host changes. A missing
//! tool fails the test with a message naming it.

use std::io::{BufRead, BufReader};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// The repository's `systemd/` folder.
fn systemd_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd")
}

fn read(name: &str) -> String {
    let path = systemd_dir().join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Runs a command to completion; a missing program fails loudly.
fn run(command: &mut Command) -> Output {
    let program = command.get_program().to_string_lossy().into_owned();
    command.output().unwrap_or_else(|e| {
        panic!(
            "cannot run {program}: {e}; these tests need systemd's tools (apt-get install \
             systemd) and util-linux's unshare, and run as root"
        )
    })
}

/// Standard output and standard error together.
fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// A folder with a copy of the built binary as `frictiond`, to mount on `/usr/local/bin`.
fn binary_folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        env!("CARGO_BIN_EXE_frictiond"),
        dir.path().join("frictiond"),
    )
    .unwrap();
    dir
}

/// `systemd-analyze verify UNIT` with the built binary at `/usr/local/bin/frictiond`.
fn verify(unit: &Path, bin: &Path) -> Output {
    assert!(
        Path::new("/usr/local/bin").is_dir(),
        "/usr/local/bin must exist to mount the binary folder on it"
    );
    run(Command::new("unshare")
        .args(["--mount", "sh", "-c"])
        .arg(format!(
            "mount --bind '{}' /usr/local/bin && exec systemd-analyze verify '{}'",
            bin.display(),
            unit.display()
        )))
}

/// The service with the real-time drop-in in its `.d` folder, as installed.
fn units_with_dropin(extra_dropin_line: &str) -> (tempfile::TempDir, PathBuf) {
    units_with_dropins(&[("frictiond-realtime.conf", extra_dropin_line)])
}

/// The service with these shipped drop-ins in its `.d` folder, each with an extra line.
fn units_with_dropins(dropins: &[(&str, &str)]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let unit = dir.path().join("frictiond.service");
    std::fs::write(&unit, read("frictiond.service")).unwrap();
    let folder = dir.path().join("frictiond.service.d");
    std::fs::create_dir(&folder).unwrap();
    for (name, extra) in dropins {
        std::fs::write(folder.join(name), read(name) + extra).unwrap();
    }
    (dir, unit)
}

#[test]
fn service_and_realtime_dropin_verify_without_warnings() {
    let bin = binary_folder();
    let (_dir, unit) = units_with_dropin("");
    let output = verify(&unit, bin.path());
    let all = text(&output);
    println!("systemd-analyze verify:\n{all}");
    assert!(output.status.success(), "verify failed:\n{all}");
    let ours: Vec<&str> = all.lines().filter(|l| l.contains("frictiond")).collect();
    assert!(ours.is_empty(), "verify complains about our units:\n{all}");

    // Both drop-ins at once, as on a rig with real-time scheduling and a remote broker.
    let (_dir, unit) =
        units_with_dropins(&[("frictiond-realtime.conf", ""), ("frictiond-mqtt.conf", "")]);
    let output = verify(&unit, bin.path());
    let all = text(&output);
    assert!(output.status.success(), "verify failed:\n{all}");
    let ours: Vec<&str> = all.lines().filter(|l| l.contains("frictiond")).collect();
    assert!(ours.is_empty(), "verify complains about our units:\n{all}");

    // The control: verify reads the drop-in and reports what is wrong in it, so a clean run
    // above means something.
    let (_dir, unit) = units_with_dropin("BogusKeyOfTheTest=1\n");
    let all = text(&verify(&unit, bin.path()));
    assert!(
        all.lines().any(|l| l.contains("frictiond-realtime.conf")
            && l.contains("Unknown key")
            && l.contains("BogusKeyOfTheTest")),
        "verify did not report the unknown key of the control drop-in:\n{all}"
    );
}

/// The overall exposure of `systemd-analyze security --offline=true`, with its report.
fn exposure(unit: &Path) -> (f64, String) {
    let output = run(Command::new("systemd-analyze")
        .args(["security", "--offline=true"])
        .arg(unit));
    let all = text(&output);
    assert!(output.status.success(), "security failed:\n{all}");
    let line = all
        .lines()
        .find(|l| l.contains("Overall exposure level for frictiond.service:"))
        .unwrap_or_else(|| panic!("no overall exposure level in:\n{all}"));
    let score = line
        .split(':')
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse::<f64>().ok())
        .unwrap_or_else(|| panic!("cannot read the exposure level of {line:?}"));
    (score, all)
}

/// The failed checks with their weight, largest first.
fn exposures(report: &str) -> Vec<String> {
    let mut rows: Vec<(f64, String)> = report
        .lines()
        .filter(|l| l.starts_with('✗'))
        .filter_map(|l| {
            let weight = l.split_whitespace().last()?.parse::<f64>().ok()?;
            let name = l.trim_start_matches('✗').split_whitespace().next()?;
            Some((weight, format!("{weight:.1} {name}")))
        })
        .collect();
    rows.sort_by(|a, b| b.0.total_cmp(&a.0));
    rows.into_iter().map(|(_, r)| r).collect()
}

#[test]
fn security_exposure_is_at_most_2() {
    let (score, report) = exposure(&systemd_dir().join("frictiond.service"));
    println!("frictiond.service: overall exposure {score:.1}");
    println!(
        "remaining exposures:\n  {}",
        exposures(&report).join("\n  ")
    );
    assert!(score <= 2.0, "exposure {score} > 2.0:\n{report}");

    // With the real-time drop-in, which gives back real-time scheduling and @resources.
    let (_dir, unit) = units_with_dropin("");
    let (rt_score, rt_report) = exposure(&unit);
    println!("frictiond.service with frictiond-realtime.conf: overall exposure {rt_score:.1}");
    assert!(
        rt_score > score,
        "the drop-in was not applied ({rt_score} <= {score}):\n{rt_report}"
    );
    assert!(
        rt_score <= 2.0,
        "exposure with the drop-in {rt_score} > 2.0:\n{rt_report}"
    );

    // With the broker drop-in too. Its only change is the allow list, which systemd's report
    // shows in the IPAddressDeny= line.
    let ip_line = |report: &str| {
        report
            .lines()
            .find(|l| l.contains("IPAddressDeny="))
            .unwrap_or_else(|| panic!("no IPAddressDeny= line in:\n{report}"))
            .to_string()
    };
    assert!(
        ip_line(&report).contains("allow list with only localhost entries"),
        "{report}"
    );
    for dropins in [
        &[("frictiond-mqtt.conf", "")][..],
        &[("frictiond-realtime.conf", ""), ("frictiond-mqtt.conf", "")],
    ] {
        let (_dir, unit) = units_with_dropins(dropins);
        let (mqtt_score, mqtt_report) = exposure(&unit);
        let names: Vec<&str> = dropins.iter().map(|d| d.0).collect();
        println!("frictiond.service with {names:?}: overall exposure {mqtt_score:.1}");
        assert!(
            ip_line(&mqtt_report).contains("allow list with non-localhost entries"),
            "the broker drop-in was not applied:\n{mqtt_report}"
        );
        assert!(
            mqtt_score <= 2.0,
            "exposure with {names:?} {mqtt_score} > 2.0:\n{mqtt_report}"
        );
    }
}

/// The broker drop-in opens one address and changes nothing else: its only setting is one
/// IPAddressAllow= of a single host, and the main unit's deny-all stays.
#[test]
fn the_broker_dropin_opens_one_address_and_nothing_else() {
    let dropin = read("frictiond-mqtt.conf");
    let mut section = "";
    let mut settings = Vec::new();
    for line in dropin.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name;
            continue;
        }
        let (key, value) = line.split_once('=').expect("key=value");
        settings.push((
            section.to_owned(),
            key.trim().to_owned(),
            value.trim().to_owned(),
        ));
    }
    assert_eq!(settings.len(), 1, "{settings:?}");
    let (section, key, value) = &settings[0];
    assert_eq!(
        (section.as_str(), key.as_str()),
        ("Service", "IPAddressAllow")
    );
    let (address, prefix) = value
        .split_once('/')
        .expect("an address with its prefix length");
    let address: std::net::IpAddr = address.parse().expect("an IP address");
    let host = if address.is_ipv4() { "32" } else { "128" };
    assert_eq!(prefix, host, "one host, not a network: {value}");
    assert!(
        !address.is_unspecified() && !address.is_loopback(),
        "{value}"
    );

    let unit = read("frictiond.service");
    assert_eq!(
        ini_value(&unit, "Service", "IPAddressDeny").as_deref(),
        Some("any")
    );
    assert_eq!(
        ini_value(&unit, "Service", "IPAddressAllow").as_deref(),
        Some("localhost")
    );
}

/// The value of `key` in `[section]` of a unit-style file, the last assignment winning.
fn ini_value(text: &str, section: &str, key: &str) -> Option<String> {
    let mut current = "";
    let mut value = None;
    for line in text.lines().map(str::trim) {
        if line.starts_with('#') || line.starts_with(';') || line.is_empty() {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = name;
        } else if let Some((k, v)) = line.split_once('=') {
            if current == section && k.trim() == key {
                value = Some(v.trim().to_owned());
            }
        }
    }
    value
}

#[test]
fn service_keeps_the_contract_with_the_daemon_and_the_front_end() {
    let unit = read("frictiond.service");
    let get = |key| ini_value(&unit, "Service", key);
    let expect = [
        ("Type", "notify"),
        ("NotifyAccess", "main"),
        ("WatchdogSec", "5s"),
        ("Restart", "on-failure"),
        ("User", "frictiond"),
        ("Group", "frictiond"),
        ("RemoveIPC", "no"),
        ("PrivateTmp", "yes"),
        ("StateDirectory", "frictiond"),
        ("RuntimeDirectory", "frictiond frictiond/iceoryx2"),
        ("RuntimeDirectoryPreserve", "yes"),
        ("CapabilityBoundingSet", "CAP_NET_RAW"),
        ("AmbientCapabilities", "CAP_NET_RAW"),
        ("RestrictRealtime", "yes"),
        (
            "ExecStart",
            "/usr/local/bin/frictiond run --config /etc/frictiond/frictiond.toml",
        ),
        (
            "ExecStartPre",
            "/usr/local/bin/frictiond validate --config /etc/frictiond/frictiond.toml",
        ),
    ];
    for (key, value) in expect {
        assert_eq!(get(key).as_deref(), Some(value), "[Service] {key}");
    }
    // DynamicUser= implies RemoveIPC=yes; PrivateUsers= would void CAP_NET_RAW on the host's
    // CAN interfaces.
    for key in ["DynamicUser", "PrivateUsers", "PrivateNetwork"] {
        assert_eq!(get(key), None, "[Service] {key} must not be set");
    }

    let dropin = read("frictiond-realtime.conf");
    let get = |key| ini_value(&dropin, "Service", key);
    assert_eq!(get("RestrictRealtime").as_deref(), Some("no"));
    assert_eq!(get("LimitMEMLOCK").as_deref(), Some("infinity"));
    assert_eq!(get("LimitRTPRIO").as_deref(), Some("49"));
}

/// The systemd-networkd binary.
fn networkd() -> PathBuf {
    [
        "/usr/lib/systemd/systemd-networkd",
        "/lib/systemd/systemd-networkd",
    ]
    .into_iter()
    .map(PathBuf::from)
    .find(|p| p.exists())
    .expect("systemd-networkd is missing (apt-get install systemd)")
}

#[test]
fn networkd_loads_the_can_files_without_complaint() {
    // Our three files and a control with an unknown key, in a folder networkd can read after
    // it drops its privileges to systemd-network.
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let ours = ["80-vcan0.netdev", "80-vcan0.network", "80-can0.network"];
    for name in ours {
        std::fs::write(dir.path().join(name), read(name)).unwrap();
    }
    let control = "99-frictiond-test-control.network";
    std::fs::write(
        dir.path().join(control),
        "[Match]\nName=frictiondctl0\n\n[CAN]\nBogusKeyOfTheTest=1\n",
    )
    .unwrap();

    // networkd in private namespaces: our folder on /etc/systemd/network, an empty /run (no
    // runtime configuration, no state files written to the host), no host interfaces.
    let script = format!(
        "mount --bind '{}' /etc/systemd/network && mount -t tmpfs tmpfs /run && \
         SYSTEMD_LOG_LEVEL=debug SYSTEMD_LOG_TARGET=console exec '{}'",
        dir.path().display(),
        networkd().display()
    );
    let mut child = Command::new("unshare")
        .args(["--mount", "--net", "sh", "-c", &script])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect(
            "cannot run unshare (util-linux), needed to run systemd-networkd in private namespaces",
        );
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    // networkd parses all files before it enumerates the links; it then runs on, so it is
    // stopped once "Enumeration completed" is logged. The timeout only guards against a hang.
    let mut log = Vec::new();
    let completed = loop {
        match rx.recv_timeout(Duration::from_secs(120)) {
            Ok(line) => {
                let done = line.contains("Enumeration completed");
                log.push(line);
                if done {
                    break true;
                }
            }
            Err(_) => break false,
        }
    };
    child.kill().ok();
    child.wait().ok();
    let log = log.join("\n");
    assert!(completed, "systemd-networkd did not start up:\n{log}");

    assert!(
        log.lines()
            .any(|l| l.contains(control) && l.contains("BogusKeyOfTheTest")),
        "networkd did not report the control's unknown key, so it did not read the folder:\n{log}"
    );
    assert!(
        log.contains("vcan0: loaded \"vcan\""),
        "networkd did not load 80-vcan0.netdev:\n{log}"
    );
    let complaints: Vec<&str> = log
        .lines()
        .filter(|l| ours.iter().any(|name| l.contains(name)))
        .collect();
    assert!(
        complaints.is_empty(),
        "networkd complains about our files:\n{}",
        complaints.join("\n")
    );
}

#[test]
fn sysusers_and_tmpfiles_create_the_user_and_the_iceoryx2_root() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    for (file, dir) in [
        ("frictiond.sysusers", "usr/lib/sysusers.d"),
        ("frictiond.tmpfiles", "usr/lib/tmpfiles.d"),
    ] {
        std::fs::create_dir_all(r.join(dir)).unwrap();
        std::fs::write(r.join(dir).join("frictiond.conf"), read(file)).unwrap();
    }
    std::fs::create_dir_all(r.join("etc")).unwrap();

    let root_arg = format!("--root={}", r.display());
    let output = run(Command::new("systemd-sysusers").arg(&root_arg));
    assert!(
        output.status.success(),
        "systemd-sysusers:\n{}",
        text(&output)
    );
    let passwd = std::fs::read_to_string(r.join("etc/passwd")).unwrap();
    let entry: Vec<&str> = passwd
        .lines()
        .find(|l| l.starts_with("frictiond:"))
        .unwrap_or_else(|| panic!("no frictiond user in:\n{passwd}"))
        .split(':')
        .collect();
    assert_eq!(entry[5], "/var/lib/frictiond");
    assert_eq!(entry[6], "/usr/sbin/nologin");
    let uid: u32 = entry[2].parse().unwrap();
    let gid: u32 = entry[3].parse().unwrap();
    let group = std::fs::read_to_string(r.join("etc/group")).unwrap();
    assert!(
        group
            .lines()
            .any(|l| l.starts_with(&format!("frictiond:x:{gid}:"))),
        "no frictiond group with GID {gid} in:\n{group}"
    );

    let output = run(Command::new("systemd-tmpfiles").args(["--create", &root_arg]));
    assert!(
        output.status.success(),
        "systemd-tmpfiles:\n{}",
        text(&output)
    );
    assert!(
        text(&output).trim().is_empty(),
        "systemd-tmpfiles complains:\n{}",
        text(&output)
    );
    for dir in ["run/frictiond", "run/frictiond/iceoryx2"] {
        let meta = std::fs::metadata(r.join(dir)).unwrap_or_else(|e| panic!("{dir}: {e}"));
        assert!(meta.is_dir(), "{dir}");
        assert_eq!(meta.mode() & 0o7777, 0o750, "{dir} mode");
        assert_eq!((meta.uid(), meta.gid()), (uid, gid), "{dir} owner");
    }
}

/// The deployment install (`systemd/install-binary.sh`): a binary without debug sections
/// under 40 MB that still runs and names its functions, and its debug info apart, found by
/// build id, from which binutils' `addr2line` maps the installed binary's code to our sources.
#[test]
fn the_installed_binary_is_stripped_and_its_debug_info_maps_it_to_the_sources() {
    let root = tempfile::tempdir().unwrap();
    let out = run(Command::new(systemd_dir().join("install-binary.sh"))
        .arg(env!("CARGO_BIN_EXE_frictiond"))
        .env("DESTDIR", root.path()));
    assert!(out.status.success(), "{}", text(&out));
    let bin = root.path().join("usr/local/bin/frictiond");
    let size = std::fs::metadata(&bin).unwrap().len();
    println!("installed binary: {:.1} MB", size as f64 / 1e6);
    assert!(size < 40_000_000, "{size} bytes");
    let version = run(Command::new(&bin).arg("--version"));
    assert!(
        text(&version).starts_with("frictiond "),
        "{}",
        text(&version)
    );

    let sections = text(&run(Command::new("readelf").args(["-S", "-W"]).arg(&bin)));
    for s in [".debug_info", ".debug_line"] {
        assert!(!sections.contains(s), "{s} left in the installed binary");
    }
    let notes = text(&run(Command::new("readelf").arg("-n").arg(&bin)));
    let id = notes
        .lines()
        .find_map(|l| l.trim().strip_prefix("Build ID: "))
        .expect("a build id")
        .trim()
        .to_string();
    let debug = root
        .path()
        .join("usr/lib/debug/.build-id")
        .join(&id[..2])
        .join(format!("{}.debug", &id[2..]));
    assert!(debug.is_file(), "{} missing", debug.display());
    println!(
        "debug info: {:.1} MB",
        std::fs::metadata(&debug).unwrap().len() as f64 / 1e6
    );

    // The symbol table stayed: the core's entry point has an address in the installed binary.
    let symbols = text(&run(Command::new("nm").arg("-C").arg(&bin)));
    let push = symbols
        .lines()
        .find(|l| l.ends_with(" frictiond::core::Core::push"))
        .expect("frictiond::core::Core::push in the symbol table");
    let addr = format!("0x{}", push.split_whitespace().next().unwrap());
    let line = |file: &Path| {
        text(&run(Command::new("addr2line")
            .arg("-e")
            .arg(file)
            .arg(&addr)))
    };
    assert!(
        line(&debug).contains("src/core/mod.rs:"),
        "{}",
        line(&debug)
    );
    assert!(line(&bin).starts_with("??"), "{}", line(&bin));
}

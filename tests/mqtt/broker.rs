//! Private mosquitto brokers and a test subscriber, for tests/mqtt.rs.
// The broker's folder is held so that it lives as long as the broker; a few fields serve only
// failure messages.
#![allow(dead_code)]

use std::fs::File;
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, Once};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rumqttc::{Client, Event, MqttOptions, NetworkOptions, Packet, QoS, RecvTimeoutError};

/// A loopback port nobody listens on now (the kernel's pick for an ephemeral bind).
pub fn free_port() -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0");
    listener.local_addr().unwrap().port()
}

/// Polls `done` every 10 ms until it holds or `timeout` passes; whether it held.
pub fn wait_until(timeout: Duration, mut done: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + timeout;
    loop {
        if done() {
            return true;
        }
        if Instant::now() >= end {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// What a broker is configured for.
#[derive(Debug, Clone, Copy)]
pub enum BrokerConf {
    /// Anyone may connect; nothing is kept across a restart.
    Anonymous,
    /// Anyone may connect; sessions and retained messages are saved every second, so a
    /// persistent subscriber's session survives a kill.
    Persistent,
    /// Only this user with this password.
    Password {
        user: &'static str,
        password: &'static str,
    },
    /// Anyone on the plain port (for the test subscriber), and a second listener on
    /// [`Broker::tls_port`] that speaks TLS only, with the server certificate of a [`Pki`]
    /// made in the broker's folder, and that requires a client certificate of its CA.
    Tls,
}

/// A test CA in a folder, with what it issued (PEM files, elliptic-curve P-256 keys, valid for
/// two days), made by the `openssl` command, and a second CA that issued nothing here.
pub struct Pki {
    pub ca: PathBuf,
    pub server_cert: PathBuf,
    pub server_key: PathBuf,
    pub client_cert: PathBuf,
    pub client_key: PathBuf,
    pub other_ca: PathBuf,
}

impl Pki {
    /// The broker's certificate names `localhost` and `127.0.0.1`.
    pub fn new(dir: &std::path::Path) -> Pki {
        let openssl = |args: &[&str]| {
            let out = Command::new("openssl")
                .args(args)
                .current_dir(dir)
                .output()
                .unwrap_or_else(|e| panic!("cannot run openssl ({e}): install Debian's openssl"));
            assert!(
                out.status.success(),
                "openssl {args:?}: {}\n{}",
                out.status,
                String::from_utf8_lossy(&out.stderr)
            );
        };
        let key = [
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
        ];
        for (name, cn) in [("ca", "frictiond test CA"), ("other-ca", "another CA")] {
            let (k, c) = (format!("{name}.key"), format!("{name}.crt"));
            let mut args = vec!["req", "-x509", "-days", "2", "-subj"];
            let subj = format!("/CN={cn}");
            args.extend([subj.as_str(), "-keyout", &k, "-out", &c]);
            args.extend(key);
            openssl(&args);
        }
        std::fs::write(
            dir.join("server.ext"),
            "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n",
        )
        .unwrap();
        std::fs::write(dir.join("client.ext"), "extendedKeyUsage=clientAuth\n").unwrap();
        for name in ["server", "client"] {
            let (k, r, c) = (
                format!("{name}.key"),
                format!("{name}.csr"),
                format!("{name}.crt"),
            );
            let subj = format!("/CN=frictiond test {name}");
            let mut args = vec!["req", "-subj", subj.as_str(), "-keyout", &k, "-out", &r];
            args.extend(key);
            openssl(&args);
            let ext = format!("{name}.ext");
            openssl(&[
                "x509",
                "-req",
                "-in",
                &r,
                "-CA",
                "ca.crt",
                "-CAkey",
                "ca.key",
                "-CAcreateserial",
                "-days",
                "2",
                "-extfile",
                &ext,
                "-out",
                &c,
            ]);
        }
        Pki {
            ca: dir.join("ca.crt"),
            server_cert: dir.join("server.crt"),
            server_key: dir.join("server.key"),
            client_cert: dir.join("client.crt"),
            client_key: dir.join("client.key"),
            other_ca: dir.join("other-ca.crt"),
        }
    }
}

/// A mosquitto process on 127.0.0.1 with its config, password file, database and log in a
/// temporary directory; killed on drop.
pub struct Broker {
    pub port: u16,
    /// The TLS listener of [`BrokerConf::Tls`].
    pub tls_port: Option<u16>,
    /// The certificates of [`BrokerConf::Tls`].
    pub pki: Option<Pki>,
    conf: PathBuf,
    log: PathBuf,
    child: Option<Child>,
    dir: tempfile::TempDir,
}

impl Broker {
    pub fn start(conf: BrokerConf) -> Broker {
        Broker::start_on(free_port(), conf)
    }

    pub fn start_on(port: u16, conf: BrokerConf) -> Broker {
        let dir = tempfile::tempdir().expect("temporary directory");
        let mut text = format!(
            "# private test broker: loopback only\n\
             listener {port} 127.0.0.1\n\
             # Stay root when started as root (ignored otherwise), so the files here stay ours.\n\
             user root\n\
             log_dest stderr\n\
             log_type error\nlog_type warning\nlog_type notice\nlog_type information\n\
             connection_messages true\n\
             set_tcp_nodelay true\n"
        );
        let (mut tls_port, mut pki) = (None, None);
        match conf {
            BrokerConf::Anonymous => text.push_str("allow_anonymous true\npersistence false\n"),
            BrokerConf::Tls => {
                let p = Pki::new(dir.path());
                let port = free_port();
                text.push_str(&format!(
                    "allow_anonymous true\npersistence false\n\
                     listener {port} 127.0.0.1\n\
                     cafile {}\ncertfile {}\nkeyfile {}\nrequire_certificate true\n",
                    p.ca.display(),
                    p.server_cert.display(),
                    p.server_key.display()
                ));
                (tls_port, pki) = (Some(port), Some(p));
            }
            BrokerConf::Persistent => text.push_str(&format!(
                "allow_anonymous true\npersistence true\npersistence_location {}/\nautosave_interval 1\n",
                dir.path().display()
            )),
            BrokerConf::Password { user, password } => {
                let file = dir.path().join("passwd");
                let status = Command::new("mosquitto_passwd")
                    .arg("-b")
                    .arg("-c")
                    .arg(&file)
                    .args([user, password])
                    .status()
                    .unwrap_or_else(|e| {
                        panic!("cannot run mosquitto_passwd ({e}): install Debian's mosquitto package")
                    });
                assert!(status.success(), "mosquitto_passwd: {status}");
                text.push_str(&format!(
                    "allow_anonymous false\npassword_file {}\npersistence false\n",
                    file.display()
                ));
            }
        }
        let conf = dir.path().join("mosquitto.conf");
        std::fs::write(&conf, text).expect("write mosquitto.conf");
        let mut broker = Broker {
            port,
            tls_port,
            pki,
            log: dir.path().join("broker.log"),
            conf,
            child: None,
            dir,
        };
        broker.spawn();
        broker
    }

    fn spawn(&mut self) {
        let log = File::options()
            .create(true)
            .append(true)
            .open(&self.log)
            .expect("broker log");
        let child = Command::new("mosquitto")
            .arg("-c")
            .arg(&self.conf)
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("broker log"))
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| {
                panic!("cannot run mosquitto ({e}): install Debian's mosquitto package")
            });
        self.child = Some(child);
        let up = wait_until(Duration::from_secs(5), || {
            if let Some(status) = self
                .child
                .as_mut()
                .and_then(|c| c.try_wait().ok().flatten())
            {
                panic!("mosquitto exited ({status}):\n{}", self.log_text());
            }
            [Some(self.port), self.tls_port]
                .into_iter()
                .flatten()
                .all(|p| TcpStream::connect(("127.0.0.1", p)).is_ok())
        });
        assert!(
            up,
            "mosquitto did not listen on {} within 5 s:\n{}",
            self.port,
            self.log_text()
        );
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Sends a signal by name (`"STOP"`, `"CONT"`) with kill(1).
    pub fn signal(&self, name: &str) {
        let pid = self.child.as_ref().expect("broker runs").id();
        let status = Command::new("kill")
            .arg(format!("-{name}"))
            .arg(pid.to_string())
            .status()
            .expect("kill(1)");
        assert!(status.success(), "kill -{name} {pid}: {status}");
    }

    /// kill -9, and waits for the process to be gone.
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Starts the broker again on the same port, with the same files.
    pub fn restart(&mut self) {
        self.kill();
        self.spawn();
    }

    pub fn dir(&self) -> &std::path::Path {
        self.dir.path()
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A message the subscriber received.
#[derive(Debug, Clone)]
pub struct Received {
    pub topic: String,
    pub payload: String,
    pub retain: bool,
    pub at: Instant,
}

#[derive(Default)]
struct SubState {
    received: Mutex<Vec<Received>>,
    subscribed: AtomicBool,
    sessions_present: Mutex<Vec<bool>>,
}

/// A subscriber (QoS 1) on its own thread that reconnects and subscribes again on every
/// connection; with a client id, its session is persistent (`clean_session = false`).
pub struct Subscriber {
    state: Arc<SubState>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

static SUBSCRIBERS: AtomicUsize = AtomicUsize::new(0);

impl Subscriber {
    pub fn start(port: u16, filter: &str, persistent_id: Option<&str>) -> Subscriber {
        let id = persistent_id.map_or_else(
            || {
                let n = SUBSCRIBERS.fetch_add(1, Ordering::Relaxed);
                format!("test-sub-{}-{n}", std::process::id())
            },
            str::to_string,
        );
        let mut options = MqttOptions::new(id, "127.0.0.1", port);
        options
            .set_keep_alive(Duration::from_secs(5))
            .set_clean_session(persistent_id.is_none())
            .set_max_packet_size(1 << 20, 1 << 20);
        let (client, mut connection) = Client::new(options, 10);
        let mut net = NetworkOptions::new();
        net.set_tcp_nodelay(true);
        connection.eventloop.set_network_options(net);
        let state = Arc::new(SubState::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (st, sp, filter) = (state.clone(), stop.clone(), filter.to_string());
        let thread = std::thread::spawn(move || {
            while !sp.load(Ordering::Relaxed) {
                match connection.recv_timeout(Duration::from_millis(200)) {
                    Ok(Ok(Event::Incoming(Packet::ConnAck(ack)))) => {
                        st.sessions_present
                            .lock()
                            .unwrap()
                            .push(ack.session_present);
                        client
                            .try_subscribe(filter.clone(), QoS::AtLeastOnce)
                            .unwrap();
                    }
                    Ok(Ok(Event::Incoming(Packet::SubAck(_)))) => {
                        st.subscribed.store(true, Ordering::Release);
                    }
                    Ok(Ok(Event::Incoming(Packet::Publish(p)))) => {
                        let at = Instant::now();
                        st.received.lock().unwrap().push(Received {
                            topic: p.topic.clone(),
                            payload: String::from_utf8_lossy(&p.payload).into_owned(),
                            retain: p.retain,
                            at,
                        });
                    }
                    Ok(Ok(_)) | Err(RecvTimeoutError::Timeout) => {}
                    Ok(Err(_)) => std::thread::sleep(Duration::from_millis(20)),
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
        });
        Subscriber {
            state,
            stop,
            thread: Some(thread),
        }
    }

    /// Waits (up to 10 s) for the first SUBACK.
    pub fn wait_subscribed(&self) {
        let ok = wait_until(Duration::from_secs(10), || {
            self.state.subscribed.load(Ordering::Acquire)
        });
        assert!(ok, "the test subscriber did not subscribe within 10 s");
    }

    pub fn received(&self) -> Vec<Received> {
        self.state.received.lock().unwrap().clone()
    }

    /// The payloads received on `topic`, in order.
    pub fn payloads(&self, topic: &str) -> Vec<String> {
        let received = self.state.received.lock().unwrap();
        received
            .iter()
            .filter(|r| r.topic == topic)
            .map(|r| r.payload.clone())
            .collect()
    }

    pub fn count(&self, topic: &str) -> usize {
        let received = self.state.received.lock().unwrap();
        received.iter().filter(|r| r.topic == topic).count()
    }

    /// `session_present` of each CONNACK so far.
    pub fn sessions_present(&self) -> Vec<bool> {
        self.state.sessions_present.lock().unwrap().clone()
    }
}

impl Drop for Subscriber {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The log events of every test in this binary (a global subscriber, since the sink logs from
/// its own runtime thread).
static LOGS: Mutex<Vec<(tracing::Level, String)>> = Mutex::new(Vec::new());

/// Installs the capturing subscriber, once per test binary.
pub fn capture_logs() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        tracing::subscriber::set_global_default(Capture).expect("no other global subscriber");
    });
}

/// The captured events whose message contains `needle`, in order.
pub fn logs_mentioning(needle: &str) -> Vec<(tracing::Level, String)> {
    let logs = LOGS.lock().unwrap();
    logs.iter()
        .filter(|(_, m)| m.contains(needle))
        .cloned()
        .collect()
}

/// A `tracing` subscriber that keeps each event's level and message.
struct Capture;

impl tracing::Subscriber for Capture {
    fn enabled(&self, _: &tracing::Metadata<'_>) -> bool {
        true
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, event: &tracing::Event<'_>) {
        let mut message = Message(String::new());
        event.record(&mut message);
        LOGS.lock()
            .unwrap()
            .push((*event.metadata().level(), message.0));
    }
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}

struct Message(String);

impl tracing::field::Visit for Message {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

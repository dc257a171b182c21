//! `[mqtt]` checked into the sink's spec: the broker's address, the topics' prefix and client
//! id (from `[rig] name` unless given), the password and the TLS files read, and the TLS
//! configuration built once here, so that `validate` reports a bad certificate or key.

use std::path::Path;
use std::time::Duration;

use super::raw::RawMqtt;
use super::Problems;
use crate::sinks::mqtt::{self, MqttSpec, MqttTls};

/// The rig's name in the default prefix and client id when `[rig] name` is unset.
const UNNAMED: &str = "unnamed-rig";

/// The sink's spec when `[mqtt]` is enabled; every problem is pushed with its key.
pub(super) fn compile_mqtt(
    m: &RawMqtt,
    rig_name: Option<&str>,
    p: &mut Problems,
) -> Option<MqttSpec> {
    if !m.enabled {
        return None;
    }
    if let Some(why) = mqtt::broker_problem(&m.broker) {
        p.push(
            "mqtt.broker",
            format!(
                "= {:?}: {why}; write HOST:PORT, e.g. \"127.0.0.1:1883\"",
                m.broker
            ),
        );
    }
    let rig = rig_name.unwrap_or(UNNAMED);
    let topic_prefix = m
        .topic_prefix
        .clone()
        .unwrap_or_else(|| format!("frictiond/{rig}"));
    if !mqtt::topic_prefix_ok(&topic_prefix) {
        p.push(
            "mqtt.topic_prefix",
            format!("= {topic_prefix:?}: topic levels without a trailing '/', '+' or '#'"),
        );
    }
    if m.qos > 1 {
        p.push("mqtt.qos", format!("= {}: 0 or 1", m.qos));
    }
    if !(m.cycle_interval_ms.is_finite() && m.cycle_interval_ms >= 0.0) {
        p.push(
            "mqtt.cycle_interval_ms",
            format!("= {}: 0 or more ms", m.cycle_interval_ms),
        );
    }
    if m.queue_len == 0 {
        p.push("mqtt.queue_len", "= 0: keep at least one point");
    }
    if !(m.keep_alive_s.is_finite() && m.keep_alive_s >= 1.0) {
        p.push(
            "mqtt.keep_alive_s",
            format!("= {}: at least 1 s", m.keep_alive_s),
        );
    }
    let password = match (&m.username, &m.password_file) {
        (None, Some(_)) => {
            p.push(
                "mqtt.password_file",
                "given without mqtt.username: set the user the password belongs to",
            );
            None
        }
        (_, None) => None,
        (Some(_), Some(path)) => match std::fs::read_to_string(path) {
            Ok(t) => Some(t.trim_end_matches(['\r', '\n']).to_string()),
            Err(e) => {
                p.push(
                    "mqtt.password_file",
                    format!("= {:?}: cannot read it: {e}", path.display().to_string()),
                );
                None
            }
        },
    };
    let tls = compile_tls(m, p);
    Some(MqttSpec {
        broker: m.broker.clone(),
        topic_prefix,
        client_id: m
            .client_id
            .clone()
            .unwrap_or_else(|| format!("frictiond-{rig}")),
        qos_cycle: m.qos.min(1),
        cycle_interval: Duration::from_secs_f64(m.cycle_interval_ms.max(0.0) / 1000.0),
        username: m.username.clone(),
        password,
        queue_len: m.queue_len.max(1),
        keep_alive: Duration::from_secs_f64(m.keep_alive_s.max(1.0)),
        tls,
    })
}

/// A file's bytes, or a problem under `key`.
fn read(p: &mut Problems, key: &str, file: &Path) -> Option<Vec<u8>> {
    match std::fs::read(file) {
        Ok(bytes) => Some(bytes),
        Err(e) => {
            p.push(
                key,
                format!("= {:?}: cannot read it: {e}", file.display().to_string()),
            );
            None
        }
    }
}

/// The TLS files of `[mqtt]` read and checked; `None` without `tls = true` or on a problem.
fn compile_tls(m: &RawMqtt, p: &mut Problems) -> Option<MqttTls> {
    if !m.tls {
        for (key, file) in [
            ("mqtt.ca_file", &m.ca_file),
            ("mqtt.cert_file", &m.cert_file),
            ("mqtt.key_file", &m.key_file),
        ] {
            if file.is_some() {
                p.push(
                    key,
                    "given without mqtt.tls = true: set it, or remove the file",
                );
            }
        }
        return None;
    }
    if let Some(why) = mqtt::tls_broker_problem(&m.broker) {
        p.push("mqtt.broker", format!("= {:?}: {why}", m.broker));
    }
    let ca_pem = match &m.ca_file {
        Some(f) => read(p, "mqtt.ca_file", f),
        None => {
            p.push(
                "mqtt.ca_file",
                "required with mqtt.tls = true: the PEM file of the CA that issued the broker's certificate (for a public CA, the system's bundle, e.g. /etc/ssl/certs/ca-certificates.crt)",
            );
            None
        }
    };
    let client = match (&m.cert_file, &m.key_file) {
        (None, None) => Some(None),
        (Some(c), Some(k)) => match (read(p, "mqtt.cert_file", c), read(p, "mqtt.key_file", k)) {
            (Some(c), Some(k)) => Some(Some((c, k))),
            _ => None,
        },
        (Some(_), None) => {
            p.push(
                "mqtt.key_file",
                "required with mqtt.cert_file: the certificate's private key",
            );
            None
        }
        (None, Some(_)) => {
            p.push(
                "mqtt.cert_file",
                "required with mqtt.key_file: the key's certificate",
            );
            None
        }
    };
    let tls = MqttTls {
        ca_pem: ca_pem?,
        client: client?,
    };
    // Built here once to report a file that is not what its key says; the sink builds it
    // again when it starts.
    if let Err(e) = mqtt::tls_client_config(&tls) {
        let file = match e.part {
            mqtt::TlsPart::Ca => &m.ca_file,
            mqtt::TlsPart::Cert => &m.cert_file,
            mqtt::TlsPart::Key => &m.key_file,
        };
        let shown = file
            .as_deref()
            .map(|f| f.display().to_string())
            .unwrap_or_default();
        p.push(e.part.key(), format!("= {shown:?}: {}", e.reason));
        return None;
    }
    Some(tls)
}

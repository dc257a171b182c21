//! TLS to the broker: the certificates the config read, and the rustls client configuration
//! built from them.

use std::fmt;
use std::sync::Arc;

use thiserror::Error;

/// TLS to the broker: whom to trust, and who we are if the broker asks. The PEM texts are read
/// by the caller (`[mqtt] ca_file`, `cert_file`, `key_file`), so that the sink does no file I/O
/// and the key stays out of every log.
#[derive(Clone, PartialEq)]
pub struct MqttTls {
    /// The certificates (PEM) of the CAs that may have issued the broker's certificate.
    pub ca_pem: Vec<u8>,
    /// A client certificate chain and its private key (both PEM), for a broker that checks
    /// its clients' certificates.
    pub client: Option<(Vec<u8>, Vec<u8>)>,
}

impl fmt::Debug for MqttTls {
    /// The sizes only: the key must never reach a log.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MqttTls")
            .field("ca_pem_bytes", &self.ca_pem.len())
            .field("client_certificate", &self.client.is_some())
            .finish()
    }
}

/// The part of [`MqttTls`] that is wrong, named by its config key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TlsPart {
    Ca,
    Cert,
    Key,
}

impl TlsPart {
    /// The `[mqtt]` key the part comes from.
    pub fn key(self) -> &'static str {
        match self {
            TlsPart::Ca => "mqtt.ca_file",
            TlsPart::Cert => "mqtt.cert_file",
            TlsPart::Key => "mqtt.key_file",
        }
    }
}

/// Why an [`MqttTls`] cannot become a TLS client configuration.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{}: {reason}", part.key())]
pub struct TlsProblem {
    pub part: TlsPart,
    pub reason: String,
}

/// The rustls client configuration of `tls`, on the `ring` provider (built here rather than by
/// rumqttc, whose own builder needs a process-wide default provider), TLS 1.2 and 1.3.
pub fn tls_client_config(tls: &MqttTls) -> Result<rustls::ClientConfig, TlsProblem> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};

    let problem = |part, reason: String| TlsProblem { part, reason };
    let certificates = |part, pem: &[u8]| -> Result<Vec<CertificateDer<'static>>, TlsProblem> {
        let certs = CertificateDer::pem_slice_iter(pem)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| problem(part, format!("not a PEM certificate file ({e})")))?;
        if certs.is_empty() {
            return Err(problem(
                part,
                "holds no certificate (no -----BEGIN CERTIFICATE----- block)".into(),
            ));
        }
        Ok(certs)
    };
    let mut roots = rustls::RootCertStore::empty();
    // A system bundle may hold a certificate webpki cannot use; the others still count, as in
    // rustls-native-certs.
    let (added, _unusable) =
        roots.add_parsable_certificates(certificates(TlsPart::Ca, &tls.ca_pem)?);
    if added == 0 {
        return Err(problem(
            TlsPart::Ca,
            "holds no usable CA certificate".into(),
        ));
    }
    // rustls deprecates `ring` for its lack of post-quantum key exchange; the alternative,
    // aws-lc-rs, needs CMake and a C toolchain on every rig. A classical key exchange is the
    // one Mosquitto and most plant brokers offer today.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let builder = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| problem(TlsPart::Ca, format!("no TLS version to offer ({e})")))?
        .with_root_certificates(roots);
    let Some((cert_pem, key_pem)) = &tls.client else {
        return Ok(builder.with_no_client_auth());
    };
    let chain = certificates(TlsPart::Cert, cert_pem)?;
    let key = PrivateKeyDer::from_pem_slice(key_pem).map_err(|e| {
        problem(
            TlsPart::Key,
            format!("no private key in it (PKCS#8, PKCS#1 or SEC1 PEM): {e}"),
        )
    })?;
    builder
        .with_client_auth_cert(chain, key)
        .map_err(|e| match e {
            rustls::Error::InconsistentKeys(_) => problem(
                TlsPart::Key,
                format!("does not go with the certificate of mqtt.cert_file ({e})"),
            ),
            e => problem(TlsPart::Key, format!("cannot be used ({e})")),
        })
}

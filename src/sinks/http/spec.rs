//! The validated `[http]` table: what the server listens on, its limits, and the control
//! token.

/// The validated `[http]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct HttpSpec {
    pub enabled: bool,
    pub listen: std::net::SocketAddr,
    pub max_updates_hz: f64,
    /// Free space below which "disk low" is raised (bytes).
    pub disk_low_bytes: u64,
    /// Largest request body on any route (bytes).
    pub max_body_bytes: u64,
    /// Requests a second per client address, sustained, and at once.
    pub rate_limit_per_s: f64,
    pub rate_burst_requests: u32,
    /// Connections and WebSocket clients open at a time.
    pub max_connections: u32,
    pub max_websocket_clients: u32,
    /// The token of the control endpoints; `None` when they are off.
    pub control_token: Option<ControlToken>,
}

/// The secret of the control endpoints. Its `Debug` does not show it.
#[derive(Clone, PartialEq, Eq)]
pub struct ControlToken(String);

impl ControlToken {
    /// The token read from its file, trimmed; the config checks its length
    /// ([`MIN_TOKEN_LEN`]).
    pub fn new(token: String) -> ControlToken {
        ControlToken(token)
    }

    /// Whether `offered` is the token, compared in time independent of where they differ.
    pub fn matches(&self, offered: &str) -> bool {
        let (a, b) = (self.0.as_bytes(), offered.as_bytes());
        a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
    }
}

impl std::fmt::Debug for ControlToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ControlToken(..)")
    }
}

/// The shortest control token accepted.
pub const MIN_TOKEN_LEN: usize = 16;

impl HttpSpec {
    /// Whether only this machine can reach the server.
    pub fn is_loopback(&self) -> bool {
        self.listen.ip().is_loopback()
    }

    /// A warning for a listen address other machines can reach, if it is one.
    pub fn exposure_warning(&self) -> Option<String> {
        (self.enabled && !self.is_loopback()).then(|| {
            format!(
                "http.listen = \"{}\" is not a loopback address: the read-only endpoints are open to the network, without a token",
                self.listen
            )
        })
    }
}

//! Placeholder of the CAN transport (replaced by the SocketCAN implementation).

use std::future::Future;
use std::sync::atomic::AtomicU64;
use std::sync::Arc;

use crate::record::{CanFrame, Record};

#[derive(Debug, thiserror::Error)]
pub enum CanError {
    #[error("{0}: no kernel CAN here")]
    NoKernelCan(String),
    #[error("bus closed")]
    Closed,
}

#[derive(Clone, Debug)]
pub struct InProcessBus {
    name: String,
    tx: tokio::sync::broadcast::Sender<CanFrame>,
}

impl InProcessBus {
    pub fn new(name: &str) -> Self {
        InProcessBus {
            name: name.into(),
            tx: tokio::sync::broadcast::channel(65536).0,
        }
    }
}

#[derive(Clone, Debug)]
pub enum CanPort {
    Kernel { interface: String },
    InProcess(InProcessBus),
}

pub struct CanRx(tokio::sync::broadcast::Receiver<CanFrame>);
pub struct CanTx(tokio::sync::broadcast::Sender<CanFrame>, String);

impl CanPort {
    pub fn interface(&self) -> &str {
        match self {
            CanPort::Kernel { interface } => interface,
            CanPort::InProcess(b) => &b.name,
        }
    }
    pub async fn open_rx(&self) -> Result<CanRx, CanError> {
        match self {
            CanPort::Kernel { interface } => Err(CanError::NoKernelCan(interface.clone())),
            CanPort::InProcess(b) => Ok(CanRx(b.tx.subscribe())),
        }
    }
    pub async fn open_tx(&self) -> Result<CanTx, CanError> {
        match self {
            CanPort::Kernel { interface } => Err(CanError::NoKernelCan(interface.clone())),
            CanPort::InProcess(b) => Ok(CanTx(b.tx.clone(), b.name.clone())),
        }
    }
}

impl CanRx {
    pub async fn recv(&mut self) -> Result<CanFrame, CanError> {
        loop {
            match self.0.recv().await {
                Ok(f) => return Ok(f),
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                Err(_) => return Err(CanError::Closed),
            }
        }
    }
}

impl CanTx {
    pub async fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let mut f = frame.clone();
        f.interface = self.1.clone();
        f.t_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as i64)
            .unwrap_or(0);
        let _ = self.0.send(f);
        Ok(())
    }
}

#[derive(Default, Debug)]
pub struct CanSourceCounters {
    pub frames: AtomicU64,
}

pub async fn run_can_source(
    port: CanPort,
    counters: Arc<CanSourceCounters>,
    mut out: impl FnMut(Record) + Send,
    shutdown: impl Future<Output = ()>,
) -> Result<(), CanError> {
    let mut rx = port.open_rx().await?;
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => return Ok(()),
            f = rx.recv() => {
                let f = f?;
                counters.frames.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                out(Record::Can(f));
            }
        }
    }
}

pub fn kernel_can_available() -> bool {
    false
}

pub fn interface_exists(_name: &str) -> bool {
    false
}

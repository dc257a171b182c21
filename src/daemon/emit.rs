//! Puts records back onto the live transports at their own pacing: sample and encoder blocks
//! onto iceoryx2, CAN frames (and scalar samples turned into CAN frames) onto a CAN port.
//! `frictiond sim` emits the simulator's records this way and `replay --to-can` a recording's.
//!
//! Each record is sent when the wall clock reaches its own time (the last sample of a block:
//! a DAQ front end publishes a block once it has acquired it). The first timed record fixes
//! the offset between record time and `CLOCK_REALTIME`; block timestamps are shifted by that
//! offset, so that they share one time base with the kernel's receive timestamps of the CAN
//! frames, as on a rig whose front end stamps with the host clock.
//!
//! A frame's hardware timestamp ([`CanFrame::hw_t_ns`]: the simulated module's sampling time,
//! see [`ScalarToCan`]) is shifted by the same offset, so it stays on the blocks' time base
//! however late the emitter sends the frame, as the stamp of an adapter with a hardware clock
//! does. The in-process bus hands it to the receivers; a kernel interface cannot carry it
//! (the receiver gets the kernel's receive time only).

use std::time::{Duration, Instant};

use thiserror::Error;

use crate::can_codec::dbc::SignalMap;
use crate::record::{CanFrame, Record, SampleClock, ScalarSample};
use crate::sim::can_out::ScalarToCan;
use crate::sources::can::{CanError, CanPort, CanTx};
use crate::sources::shm::{ShmError, ShmPublisher};

#[derive(Debug, Error)]
pub enum EmitError {
    #[error("shared memory: {0}")]
    Shm(#[from] ShmError),
    #[error("CAN: {0}")]
    Can(#[from] CanError),
    #[error("cannot start the CAN runtime: {0}")]
    Runtime(std::io::Error),
}

/// What an emitter sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct EmitCounters {
    /// Blocks published on iceoryx2.
    pub blocks: u64,
    /// CAN frames sent.
    pub frames: u64,
    /// Blocks that could not be published (too large, iceoryx2 failure).
    pub block_errors: u64,
    /// Frames that could not be sent.
    pub frame_errors: u64,
    /// Records with no transport here (a block without shared memory, a scalar without a
    /// CAN mapping, a frame without a CAN port, operator events).
    pub not_sent: u64,
    /// Records sent more than 5 ms after their time (the emitter fell behind).
    pub late: u64,
}

/// The CAN half of an emitter: a port, a small runtime to drive its async sender, and the
/// DBC encoder of the scalar samples.
struct CanOut {
    tx: CanTx,
    interface: String,
    runtime: tokio::runtime::Runtime,
    to_can: Option<ScalarToCan>,
}

/// Sends records onto iceoryx2 and CAN at their own pacing.
pub struct Emitter {
    shm: Option<ShmPublisher>,
    can: Option<CanOut>,
    /// (wall instant, record time) of the first timed record.
    origin: Option<(Instant, i64)>,
    /// Added to block timestamps: `CLOCK_REALTIME` at the origin minus its record time.
    restamp_ns: i64,
    counters: EmitCounters,
    scalars: Vec<ScalarSample>,
    frames: Vec<CanFrame>,
}

/// The host clock now in ns: `CLOCK_REALTIME` without its steps
/// ([`crate::sources::can::realtime_now_ns`], the clock the CAN frames are stamped with).
pub fn realtime_ns() -> i64 {
    crate::sources::can::realtime_now_ns()
}

/// `record` with its block timestamps shifted by `offset_ns`.
fn restamped(record: &Record, offset_ns: i64) -> Record {
    let mut r = record.clone();
    match &mut r {
        Record::Encoder(b) => b.t_ns.iter_mut().for_each(|t| *t += offset_ns),
        Record::Samples(b) => {
            if let SampleClock::Time { t0_ns, .. } = &mut b.clock {
                *t0_ns += offset_ns;
            }
        }
        _ => {}
    }
    r
}

impl Emitter {
    /// An emitter onto `shm` and `can` (either may be absent); scalar samples of the channels
    /// that `signals` maps become CAN frames.
    pub fn new(
        shm: Option<ShmPublisher>,
        can: Option<&CanPort>,
        signals: Option<&SignalMap>,
    ) -> Result<Emitter, EmitError> {
        let can = match can {
            Some(port) => {
                let runtime = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .map_err(EmitError::Runtime)?;
                let tx = runtime.block_on(port.open_tx())?;
                Some(CanOut {
                    tx,
                    interface: port.interface().to_string(),
                    runtime,
                    to_can: signals.map(ScalarToCan::new),
                })
            }
            None => None,
        };
        Ok(Emitter {
            shm,
            can,
            origin: None,
            restamp_ns: 0,
            counters: EmitCounters::default(),
            scalars: Vec::new(),
            frames: Vec::new(),
        })
    }

    pub fn counters(&self) -> EmitCounters {
        self.counters
    }

    /// Seconds of record time emitted since the first timed record.
    /// The offset from record time to the emitted time base (ns): what is added to block
    /// timestamps and hardware timestamps; 0 before the first timed record.
    pub fn restamp_ns(&self) -> i64 {
        self.restamp_ns
    }

    pub fn elapsed_record_s(&self, record: &Record) -> Option<f64> {
        let (_, t0) = self.origin?;
        record.end_ns().map(|t| (t - t0) as f64 * 1e-9)
    }

    /// Emits `records` in order; consecutive scalar samples of one instant are encoded
    /// together, so signals of one message share a frame.
    pub fn emit_all(&mut self, records: &[Record]) {
        for record in records {
            if let Record::Scalar(s) = record {
                if self.scalars.last().is_some_and(|l| l.t_ns != s.t_ns) {
                    self.flush_scalars();
                }
                self.scalars.push(*s);
                continue;
            }
            self.flush_scalars();
            self.emit(record);
        }
        self.flush_scalars();
    }

    fn flush_scalars(&mut self) {
        if self.scalars.is_empty() {
            return;
        }
        let t = self.scalars[0].t_ns;
        self.frames.clear();
        if let Some(CanOut {
            to_can: Some(to_can),
            interface,
            ..
        }) = &mut self.can
        {
            to_can.frames(&self.scalars, interface, &mut self.frames);
        }
        if self.frames.is_empty() {
            self.counters.not_sent += self.scalars.len() as u64;
        } else {
            self.wait_for(t);
            let frames = std::mem::take(&mut self.frames);
            for f in &frames {
                self.send_frame(f);
            }
            self.frames = frames;
        }
        self.scalars.clear();
    }

    /// Emits one record when its time has come.
    pub fn emit(&mut self, record: &Record) {
        if let Some(t) = record.end_ns() {
            self.wait_for(t);
        }
        match record {
            Record::Encoder(_) | Record::Samples(_) => {
                let Some(shm) = &mut self.shm else {
                    self.counters.not_sent += 1;
                    return;
                };
                match shm.publish(&restamped(record, self.restamp_ns)) {
                    Ok(()) => self.counters.blocks += 1,
                    Err(e) => {
                        if self.counters.block_errors == 0 {
                            tracing::warn!(error = %e, "a block could not be published");
                        }
                        self.counters.block_errors += 1;
                    }
                }
            }
            Record::Can(f) => self.send_frame(f),
            Record::Scalar(_) | Record::Event(_) => self.counters.not_sent += 1,
        }
    }

    fn send_frame(&mut self, frame: &CanFrame) {
        let Some(can) = &mut self.can else {
            self.counters.not_sent += 1;
            return;
        };
        let sent = match frame.hw_t_ns {
            Some(hw) => &CanFrame {
                hw_t_ns: Some(hw + self.restamp_ns),
                ..frame.clone()
            },
            None => frame,
        };
        match can.runtime.block_on(can.tx.send(sent)) {
            Ok(()) => self.counters.frames += 1,
            Err(e) => {
                if self.counters.frame_errors == 0 {
                    tracing::warn!(error = %e, "a CAN frame could not be sent");
                }
                self.counters.frame_errors += 1;
            }
        }
    }

    /// Sleeps until the wall clock reaches record time `t_ns` (real-time pacing).
    fn wait_for(&mut self, t_ns: i64) {
        let (wall0, t0) = match self.origin {
            Some(origin) => origin,
            None => {
                self.restamp_ns = realtime_ns() - t_ns;
                *self.origin.insert((Instant::now(), t_ns))
            }
        };
        if t_ns <= t0 {
            return;
        }
        let due = wall0 + Duration::from_nanos((t_ns - t0) as u64);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        } else if now - due > Duration::from_millis(5) {
            self.counters.late += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::config::{Config, DbcSource};
    use crate::sources::can::InProcessBus;

    fn demo_config() -> Config {
        let dbc = [DbcSource {
            name: "frictiond.dbc".into(),
            origin: "frictiond.dbc".into(),
            text: include_str!("../../config/frictiond.dbc").into(),
        }];
        Config::from_toml_str_with_dbc(
            include_str!("../../config/demo.toml"),
            Path::new("demo.toml"),
            &[],
            &dbc,
        )
        .unwrap()
    }

    /// A starved emitter sends its torque frames late, but each carries its sample's time on
    /// the blocks' time base: the delay is in the receive stamp only.
    #[test]
    fn a_late_emitter_delays_the_receive_stamp_not_the_hardware_stamp() {
        let config = demo_config();
        let torque = config
            .core
            .channels
            .iter()
            .position(|c| c.name == "torque")
            .unwrap() as u16;
        let port = CanPort::InProcess(InProcessBus::new("sim0"));
        let runtime = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        let mut rx = runtime.block_on(port.open_rx()).unwrap();
        let mut emitter =
            Emitter::new(None, Some(&port), config.core.signal_map.as_deref()).unwrap();
        // 1 kHz samples; after the fifth the emitter's thread is kept off the CPU for 60 ms.
        let t0 = 5_000_000_000i64;
        let sample = |i: i64| {
            Record::Scalar(ScalarSample {
                t_ns: t0 + i * 1_000_000,
                channel: torque,
                value: -40.0 + i as f64,
            })
        };
        emitter.emit_all(&(0..5).map(sample).collect::<Vec<_>>());
        std::thread::sleep(Duration::from_millis(60));
        emitter.emit_all(&(5..10).map(sample).collect::<Vec<_>>());
        assert_eq!(emitter.counters().frames, 10);
        assert!(emitter.counters().late > 0, "{:?}", emitter.counters());
        let offset = emitter.restamp_ns();
        let mut delays = Vec::new();
        for i in 0..10 {
            let f = rx.try_recv().expect("a frame").unwrap();
            let hw = f.hw_t_ns.expect("a hardware stamp");
            assert_eq!(hw - offset, t0 + i * 1_000_000, "frame {i}");
            delays.push(f.t_ns - hw);
        }
        // The first late frame left at least 59 ms after its sample's time (the stall less
        // the millisecond between its sample and the one before).
        assert!(delays[5] >= 50_000_000, "{delays:?}");
    }
}

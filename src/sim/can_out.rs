//! The simulated rig over CAN: slow scalar samples turned into the CAN frames a real rig
//! sends, through the DBC, so that the core's decode stage sees what it sees on the rig.
//!
//! Pure: [`ScalarToCan`] maps channels to DBC messages once and then encodes samples; it
//! reads no file and no clock.

use std::collections::BTreeMap;

use crate::can_codec::dbc::SignalMap;
use crate::record::{CanFrame, Record, ScalarSample};

/// Where one channel's samples go: message, signal, multiplexer switch.
#[derive(Debug, Clone)]
struct Route {
    message: String,
    signal: String,
    mux: Option<(String, u64)>,
}

/// The samples of one frame: (time, message, multiplexer value), the signal values, and the
/// multiplexer switch's name.
type Group<'a> = (
    (i64, &'a str, Option<u64>),
    Vec<(&'a str, f64)>,
    Option<&'a str>,
);

/// Turns scalar samples of the `[can]`-mapped channels into CAN frames through the DBC.
#[derive(Debug, Clone)]
pub struct ScalarToCan {
    map: SignalMap,
    /// The route of each channel, by channel index.
    routes: BTreeMap<u16, Route>,
}

impl ScalarToCan {
    /// The converter for every channel `map` maps (the first mapping of a channel counts).
    pub fn new(map: &SignalMap) -> ScalarToCan {
        let mut routes = BTreeMap::new();
        for ch in map.channels() {
            if routes.contains_key(&ch) {
                continue;
            }
            if let Some(s) = map.signal_of(ch) {
                routes.insert(
                    ch,
                    Route {
                        message: s.message.to_string(),
                        signal: s.signal.to_string(),
                        mux: s.mux.map(|(n, v)| (n.to_string(), v)),
                    },
                );
            }
        }
        ScalarToCan {
            map: map.clone(),
            routes,
        }
    }

    /// Whether samples of `channel` are sent over CAN.
    pub fn handles(&self, channel: u16) -> bool {
        self.routes.contains_key(&channel)
    }

    /// Appends the frames that carry `scalars` (one tick: samples in time order) to `out`.
    /// Samples of one message (and multiplexer value) with the same timestamp share a frame,
    /// as a measuring module sends them; the frame has the samples' time and `interface`,
    /// and the samples' time as its hardware timestamp too: the simulated module's clock is the
    /// rig's, as with an adapter that stamps frames in hardware on the DAQ's time base.
    /// Samples of channels without a route are left out (see [`ScalarToCan::handles`]);
    /// samples the DBC cannot encode (a non-finite value) are dropped, as a module that
    /// fails to measure sends nothing.
    pub fn frames(&mut self, scalars: &[ScalarSample], interface: &str, out: &mut Vec<CanFrame>) {
        // Group by (time, message, mux value) in order of first appearance.
        let mut groups: Vec<Group<'_>> = Vec::new();
        for s in scalars {
            let Some(r) = self.routes.get(&s.channel) else {
                continue;
            };
            let key = (s.t_ns, r.message.as_str(), r.mux.as_ref().map(|m| m.1));
            let g = match groups.iter_mut().position(|g| g.0 == key) {
                Some(i) => &mut groups[i],
                None => {
                    groups.push((key, Vec::new(), r.mux.as_ref().map(|m| m.0.as_str())));
                    groups.last_mut().expect("just pushed")
                }
            };
            g.1.push((r.signal.as_str(), s.value));
        }
        for ((t_ns, message, mux_value), mut values, mux_name) in groups {
            if let (Some(name), Some(v)) = (mux_name, mux_value) {
                values.insert(0, (name, v as f64));
            }
            if let Ok(mut frame) = self.map.encode(message, &values) {
                frame.t_ns = t_ns;
                frame.hw_t_ns = Some(t_ns);
                frame.interface = interface.to_string();
                out.push(frame);
            }
        }
    }

    /// Replaces, in a batch of records, the scalar samples of the routed channels by their
    /// CAN frames, in place: each run of consecutive scalar records becomes its unrouted
    /// scalars followed by the frames of the routed ones.
    pub fn convert_records(&mut self, records: &mut Vec<Record>, interface: &str) {
        let mut out = Vec::with_capacity(records.len());
        let mut run: Vec<ScalarSample> = Vec::new();
        let mut frames = Vec::new();
        let flush = |run: &mut Vec<ScalarSample>,
                     out: &mut Vec<Record>,
                     frames: &mut Vec<CanFrame>,
                     this: &mut ScalarToCan| {
            if run.is_empty() {
                return;
            }
            for s in run.iter().filter(|s| !this.handles(s.channel)) {
                out.push(Record::Scalar(*s));
            }
            frames.clear();
            this.frames(run, interface, frames);
            out.extend(frames.drain(..).map(Record::Can));
            run.clear();
        };
        for r in records.drain(..) {
            match r {
                Record::Scalar(s) => run.push(s),
                other => {
                    flush(&mut run, &mut out, &mut frames, self);
                    out.push(other);
                }
            }
        }
        flush(&mut run, &mut out, &mut frames, self);
        *records = out;
    }
}

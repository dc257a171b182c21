//! The outbox: our bounded queue of what goes to the broker, and the record of what rumqttc
//! holds. A pure state machine: the feed pushes into it, the feeder takes from it, and the
//! connection task reports rumqttc's events to it.

use std::collections::{HashMap, VecDeque};
use std::fmt;
use std::time::{Duration, Instant};

use rumqttc::{Event, Incoming, Outgoing, Request};
use serde::Serialize;

use super::{MqttCounters, MqttSpec, CYCLE_BACKLOG, MAX_PAYLOAD, OFFLINE, WINDOW};

/// Why the feed refused a value.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Rejected {
    Serialize(String),
    TooLarge(usize),
}

impl fmt::Display for Rejected {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Rejected::Serialize(e) => write!(f, "cannot be written as JSON: {e}"),
            Rejected::TooLarge(n) => write!(f, "is {n} bytes of JSON, over {MAX_PAYLOAD}"),
        }
    }
}

pub(super) fn encode<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, Rejected> {
    let bytes = serde_json::to_vec(value).map_err(|e| Rejected::Serialize(e.to_string()))?;
    if bytes.len() > MAX_PAYLOAD {
        return Err(Rejected::TooLarge(bytes.len()));
    }
    Ok(bytes)
}

/// What a message is; its topic, QoS and retain flag follow from it ([`Shared::route`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    Cycle,
    Point,
    Alarm,
    /// `online` with the latest status.
    Status,
    Offline,
}

impl Kind {
    pub(super) fn name(self) -> &'static str {
        match self {
            Kind::Cycle => "cycle",
            Kind::Point => "point",
            Kind::Alarm => "alarm",
            Kind::Status => "status",
            Kind::Offline => "offline status",
        }
    }

    /// Whether a copy is kept while the message is on its way, to send it again.
    pub(super) fn requeues(self) -> bool {
        matches!(self, Kind::Point | Kind::Alarm | Kind::Offline)
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Msg {
    /// The order points and alarms were queued in, kept when they are requeued.
    seq: u64,
    pub(super) kind: Kind,
    pub(super) payload: Vec<u8>,
}

/// Where the offline status of [`MqttClient::stop`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Offline {
    NotRequested,
    Requested,
    Handed,
    Acked,
}

/// What the feeder should do next.
#[derive(Debug, PartialEq, Eq)]
pub(super) enum Next {
    Send(Msg),
    /// Nothing to send before this time (a rate-limited cycle).
    At(Instant),
    /// Nothing to send until woken.
    Idle,
}

/// Counts kept in the outbox; the queue lengths come from the queues themselves.
#[derive(Debug, Clone, Default)]
pub(super) struct Counts {
    connects: u64,
    connection_errors: u64,
    cycles_sent: u64,
    cycles_skipped_rate: u64,
    pub(super) cycles_dropped_disconnected: u64,
    cycles_dropped_backlog: u64,
    points_sent: u64,
    points_dropped: u64,
    points_requeued: u64,
    alarms_sent: u64,
    alarms_dropped: u64,
    statuses_sent: u64,
    payloads_rejected: u64,
}

/// What the feed noted for the feeder to log, since the core thread logs nothing.
#[derive(Debug, Default)]
pub(super) struct Notes {
    /// A drop for a full queue began an overflow (cleared when a message fits again).
    overflowing: bool,
    pub(super) overflow_unlogged: bool,
    /// The first refused value of each kind.
    pub(super) rejected: Vec<(Kind, Rejected)>,
    rejected_kinds_seen: Vec<Kind>,
}

/// Our bounded queue and the record of what rumqttc holds. The source of truth for points
/// and alarms: one leaves only when the broker acknowledged it, or to make room.
pub(super) struct Outbox {
    pub(super) queue_len: usize,
    cycle_interval: Duration,
    /// The start of `{"state":"online","client_id":"…"` (without the closing brace).
    online_head: String,
    points: VecDeque<Msg>,
    alarms: VecDeque<Msg>,
    cycles: VecDeque<Msg>,
    /// The latest status JSON, kept for every online message.
    status: Option<Vec<u8>>,
    /// A status newer than the one last sent is waiting.
    status_dirty: bool,
    /// A connection came up; its online status goes first.
    announce: bool,
    pub(super) offline: Offline,
    /// Handed to rumqttc, oldest first, not yet written (`Outgoing::Publish`).
    pub(super) handed: VecDeque<Msg>,
    /// Written with QoS 1, by packet id, not yet acknowledged.
    inflight: HashMap<u16, Msg>,
    /// Taken by rumqttc but held back for a packet id still in use (`Outgoing::AwaitAck`);
    /// written when that id is acknowledged. Does not happen with a broker that acknowledges
    /// in order, but would otherwise shift the mapping by one.
    collided: Option<Msg>,
    pub(super) connected: bool,
    last_cycle_sent: Option<Instant>,
    next_seq: u64,
    /// Points and alarms in `points`/`alarms` or on their way.
    pub(super) points_unacked: usize,
    pub(super) alarms_unacked: usize,
    last_error: Option<String>,
    pub(super) counts: Counts,
    pub(super) notes: Notes,
}

impl Outbox {
    pub(super) fn new(spec: &MqttSpec) -> Outbox {
        // Serialising a string cannot fail.
        let id = serde_json::to_string(&spec.client_id).unwrap_or_else(|_| "\"\"".into());
        Outbox {
            queue_len: spec.queue_len,
            cycle_interval: spec.cycle_interval,
            online_head: format!(r#"{{"state":"online","client_id":{id}"#),
            // Room for a typical outage up front, so queuing does not reallocate then.
            points: VecDeque::with_capacity(spec.queue_len.min(4096)),
            alarms: VecDeque::new(),
            cycles: VecDeque::with_capacity(CYCLE_BACKLOG),
            status: None,
            status_dirty: false,
            announce: false,
            offline: Offline::NotRequested,
            handed: VecDeque::with_capacity(WINDOW),
            inflight: HashMap::with_capacity(WINDOW),
            collided: None,
            connected: false,
            last_cycle_sent: None,
            next_seq: 0,
            points_unacked: 0,
            alarms_unacked: 0,
            last_error: None,
            counts: Counts::default(),
            notes: Notes::default(),
        }
    }

    pub(super) fn counters(&self) -> MqttCounters {
        let c = &self.counts;
        MqttCounters {
            connected: self.connected,
            connects: c.connects,
            connection_errors: c.connection_errors,
            last_error: self.last_error.clone(),
            cycles_sent: c.cycles_sent,
            cycles_skipped_rate: c.cycles_skipped_rate,
            cycles_dropped_disconnected: c.cycles_dropped_disconnected,
            cycles_dropped_backlog: c.cycles_dropped_backlog,
            points_sent: c.points_sent,
            points_queued_now: self.points_unacked as u64,
            points_dropped: c.points_dropped,
            points_requeued: c.points_requeued,
            alarms_sent: c.alarms_sent,
            alarms_queued_now: self.alarms_unacked as u64,
            alarms_dropped: c.alarms_dropped,
            statuses_sent: c.statuses_sent,
            payloads_rejected: c.payloads_rejected,
        }
    }

    pub(super) fn set_connected(&mut self, connected: bool) {
        self.connected = connected;
    }

    /// Messages rumqttc holds for us: the window's fill.
    fn in_transit(&self) -> usize {
        self.handed.len() + self.inflight.len() + usize::from(self.collided.is_some())
    }

    fn seq(&mut self) -> u64 {
        self.next_seq += 1;
        self.next_seq
    }

    /// Queues a message from the feed; whether the feeder has something new to look at.
    pub(super) fn push(&mut self, kind: Kind, payload: Vec<u8>) -> bool {
        let seq = self.seq();
        let msg = Msg { seq, kind, payload };
        match kind {
            Kind::Cycle => self.push_cycle(msg),
            Kind::Point | Kind::Alarm => self.push_queued(msg),
            Kind::Status => self.push_status(msg.payload),
            // The feed has no offline status to give.
            Kind::Offline => false,
        }
    }

    fn push_cycle(&mut self, msg: Msg) -> bool {
        if !self.connected || self.offline != Offline::NotRequested {
            self.counts.cycles_dropped_disconnected += 1;
            return false;
        }
        if !self.cycle_interval.is_zero() {
            // The newest of an interval wins: the one waiting is replaced.
            if self.cycles.pop_front().is_some() {
                self.counts.cycles_skipped_rate += 1;
            }
        } else if self.cycles.len() >= CYCLE_BACKLOG {
            self.cycles.pop_front();
            self.counts.cycles_dropped_backlog += 1;
        }
        self.cycles.push_back(msg);
        true
    }

    /// A point or an alarm. In a full queue the oldest queued alarm makes room (alarms are
    /// transient; a point is a measurement); a point that still finds no room is dropped and
    /// counted, as is an alarm.
    fn push_queued(&mut self, msg: Msg) -> bool {
        if self.points_unacked + self.alarms_unacked >= self.queue_len {
            if self.alarms.pop_front().is_some() {
                self.alarms_unacked -= 1;
                self.counts.alarms_dropped += 1;
            } else {
                match msg.kind {
                    Kind::Point => self.counts.points_dropped += 1,
                    _ => self.counts.alarms_dropped += 1,
                }
                self.note_overflow();
                return true;
            }
            self.note_overflow();
        } else {
            self.notes.overflowing = false;
        }
        match msg.kind {
            Kind::Point => {
                self.points_unacked += 1;
                self.points.push_back(msg);
            }
            _ => {
                self.alarms_unacked += 1;
                self.alarms.push_back(msg);
            }
        }
        true
    }

    fn note_overflow(&mut self) {
        if !self.notes.overflowing {
            self.notes.overflowing = true;
            self.notes.overflow_unlogged = true;
        }
    }

    fn push_status(&mut self, payload: Vec<u8>) -> bool {
        if self.offline != Offline::NotRequested {
            return false;
        }
        self.status = Some(payload);
        self.status_dirty = true;
        true
    }

    /// Counts a value the feed refused, and notes the first of each kind for the log.
    pub(super) fn reject(&mut self, kind: Kind, why: Rejected) {
        self.counts.payloads_rejected += 1;
        match kind {
            Kind::Point => self.counts.points_dropped += 1,
            Kind::Alarm => self.counts.alarms_dropped += 1,
            Kind::Cycle | Kind::Status | Kind::Offline => {}
        }
        if !self.notes.rejected_kinds_seen.contains(&kind) {
            self.notes.rejected_kinds_seen.push(kind);
            self.notes.rejected.push((kind, why));
        }
    }

    pub(super) fn request_offline(&mut self) {
        if self.offline == Offline::NotRequested {
            self.offline = Offline::Requested;
        }
    }

    /// The next message to hand to rumqttc, in this order: the online status of a new
    /// connection (it must come first), a newer status, the points and alarms in the order
    /// they came, then (unless stopping) a cycle when its interval allows, and when stopping
    /// the offline status after everything queued.
    pub(super) fn next(&mut self, now: Instant) -> Next {
        if !self.connected || self.in_transit() >= WINDOW {
            return Next::Idle;
        }
        if self.announce || self.status_dirty {
            self.announce = false;
            self.status_dirty = false;
            let payload = self.online_payload();
            let seq = self.seq();
            return Next::Send(Msg {
                seq,
                kind: Kind::Status,
                payload,
            });
        }
        if let Some(msg) = self.pop_queued() {
            return Next::Send(msg);
        }
        if self.offline != Offline::NotRequested {
            return self.next_offline();
        }
        self.next_cycle(now)
    }

    fn online_payload(&self) -> Vec<u8> {
        let mut p = Vec::with_capacity(
            self.online_head.len() + 12 + self.status.as_ref().map_or(0, Vec::len),
        );
        p.extend_from_slice(self.online_head.as_bytes());
        if let Some(status) = &self.status {
            p.extend_from_slice(br#","status":"#);
            p.extend_from_slice(status);
        }
        p.push(b'}');
        p
    }

    /// The older of the first queued point and the first queued alarm.
    fn pop_queued(&mut self) -> Option<Msg> {
        let point = self.points.front().map(|m| m.seq);
        let alarm = self.alarms.front().map(|m| m.seq);
        match (point, alarm) {
            (Some(p), Some(a)) if a < p => self.alarms.pop_front(),
            (Some(_), _) => self.points.pop_front(),
            (None, Some(_)) => self.alarms.pop_front(),
            (None, None) => None,
        }
    }

    fn next_offline(&mut self) -> Next {
        if self.offline != Offline::Requested {
            return Next::Idle;
        }
        self.offline = Offline::Handed;
        let seq = self.seq();
        Next::Send(Msg {
            seq,
            kind: Kind::Offline,
            payload: OFFLINE.to_vec(),
        })
    }

    fn next_cycle(&mut self, now: Instant) -> Next {
        if self.cycles.is_empty() {
            return Next::Idle;
        }
        if let Some(last) = self.last_cycle_sent {
            let due = last + self.cycle_interval;
            if now < due {
                return Next::At(due);
            }
        }
        self.last_cycle_sent = Some(now);
        self.cycles.pop_front().map_or(Next::Idle, Next::Send)
    }

    /// A message the feeder could not hand over goes back where it came from.
    pub(super) fn unhand(&mut self, msg: Msg) {
        match msg.kind {
            Kind::Point => self.points.push_front(msg),
            Kind::Alarm => self.alarms.push_front(msg),
            Kind::Cycle => self.cycles.push_front(msg),
            Kind::Status => self.status_dirty = true,
            Kind::Offline => self.offline = Offline::Requested,
        }
    }

    /// A connection is up (CONNACK): its online status goes out first.
    pub(super) fn on_connected(&mut self) {
        self.connected = true;
        self.announce = true;
        self.counts.connects += 1;
    }

    /// Follows rumqttc's events: a written message moves from `handed` to `inflight` (or is
    /// done, at QoS 0), an acknowledged one is done. Whether the window got room.
    pub(super) fn on_event(&mut self, event: &Event) -> bool {
        match event {
            Event::Outgoing(Outgoing::Publish(pkid)) => {
                let msg = match self.collided.take() {
                    Some(m) => Some(m),
                    None => self.handed.pop_front(),
                };
                let Some(msg) = msg else {
                    tracing::error!(
                        pkid,
                        "mqtt: rumqttc wrote a publish the outbox did not hand it"
                    );
                    return false;
                };
                if *pkid == 0 {
                    self.done(msg);
                    true
                } else {
                    self.inflight.insert(*pkid, msg);
                    false
                }
            }
            Event::Outgoing(Outgoing::AwaitAck(pkid)) => {
                tracing::debug!(pkid, "mqtt: packet id collision, rumqttc waits for its ack");
                self.collided = self.handed.pop_front();
                false
            }
            Event::Incoming(Incoming::PubAck(ack)) => match self.inflight.remove(&ack.pkid) {
                Some(msg) => {
                    self.done(msg);
                    true
                }
                None => false,
            },
            _ => false,
        }
    }

    /// A message the broker has (QoS 1) or that is written (QoS 0).
    fn done(&mut self, msg: Msg) {
        match msg.kind {
            Kind::Cycle => self.counts.cycles_sent += 1,
            Kind::Point => {
                self.counts.points_sent += 1;
                self.points_unacked -= 1;
            }
            Kind::Alarm => {
                self.counts.alarms_sent += 1;
                self.alarms_unacked -= 1;
            }
            Kind::Status => self.counts.statuses_sent += 1,
            Kind::Offline => self.offline = Offline::Acked,
        }
    }

    /// After `EventLoop::poll` failed. rumqttc has already moved its unacknowledged publishes
    /// and the requests left in its channel to `pending` (`EventLoop::clean`, for an error on
    /// an established connection; a failed connect leaves both alone). `events` are those it
    /// had buffered and not yielded; `pending` is rumqttc's copy, taken away so it replays
    /// nothing itself.
    ///
    /// `pending` holds the unacknowledged publishes (as many as `inflight` once the events
    /// are applied) and then the front of `handed` that was still in the channel. Whatever
    /// the feeder handed after that drain is still in the channel, stays in `handed`, and is
    /// written first on the next connection. Everything else that is ours goes back to the
    /// front of its queue, oldest first; cycles are dropped, the status is sent anew with the
    /// next online message.
    pub(super) fn on_disconnect(
        &mut self,
        events: impl IntoIterator<Item = Event>,
        pending: VecDeque<Request>,
    ) {
        for event in events {
            self.on_event(&event);
        }
        self.connected = false;
        let taken = pending
            .iter()
            .filter(|r| matches!(r, Request::Publish(_)))
            .count();
        let drained = taken
            .saturating_sub(self.inflight.len())
            .min(self.handed.len());
        let mut back: Vec<Msg> = self.inflight.drain().map(|(_, m)| m).collect();
        back.extend(self.handed.drain(..drained));
        back.extend(self.collided.take());
        back.sort_by_key(|m| m.seq);
        for msg in back.into_iter().rev() {
            self.requeue(msg);
        }
        self.counts.cycles_dropped_disconnected += self.cycles.len() as u64;
        self.cycles.clear();
    }

    fn requeue(&mut self, msg: Msg) {
        match msg.kind {
            Kind::Point => {
                self.counts.points_requeued += 1;
                self.points.push_front(msg);
            }
            Kind::Alarm => self.alarms.push_front(msg),
            Kind::Cycle => self.counts.cycles_dropped_disconnected += 1,
            Kind::Status => {}
            Kind::Offline => self.offline = Offline::Requested,
        }
    }

    pub(super) fn on_error(&mut self, text: String) {
        self.counts.connection_errors += 1;
        self.last_error = Some(text);
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_spec as spec;
    use super::*;
    use rumqttc::QoS;

    fn outbox(queue_len: usize, cycle_interval: Duration) -> Outbox {
        let mut o = Outbox::new(&MqttSpec {
            queue_len,
            cycle_interval,
            ..spec()
        });
        o.on_connected();
        // The online status of the connection.
        assert!(matches!(
            o.next(Instant::now()),
            Next::Send(Msg {
                kind: Kind::Status,
                ..
            })
        ));
        o
    }

    /// Hands over what the outbox has, as the feeder does, and returns the kinds and payloads.
    fn hand_all(o: &mut Outbox) -> Vec<(Kind, String)> {
        let mut out = Vec::new();
        while let Next::Send(m) = o.next(Instant::now()) {
            out.push((m.kind, String::from_utf8(m.payload.clone()).unwrap()));
            o.handed.push_back(m);
        }
        out
    }

    fn publish() -> Request {
        Request::Publish(rumqttc::Publish::new("t", QoS::AtLeastOnce, vec![]))
    }

    fn written(pkid: u16) -> Event {
        Event::Outgoing(Outgoing::Publish(pkid))
    }

    fn acked(pkid: u16) -> Event {
        Event::Incoming(Incoming::PubAck(rumqttc::PubAck::new(pkid)))
    }

    fn payloads(q: &VecDeque<Msg>) -> Vec<String> {
        q.iter()
            .map(|m| String::from_utf8(m.payload.clone()).unwrap())
            .collect()
    }

    #[test]
    fn a_full_queue_drops_the_oldest_alarm_before_any_point() {
        let mut o = outbox(3, Duration::ZERO);
        o.push(Kind::Alarm, b"a1".to_vec());
        o.push(Kind::Point, b"p1".to_vec());
        o.push(Kind::Point, b"p2".to_vec());
        // Full: the alarm makes room for the point.
        o.push(Kind::Point, b"p3".to_vec());
        assert_eq!(payloads(&o.points), ["p1", "p2", "p3"]);
        assert!(o.alarms.is_empty());
        // Full of points: a new point or alarm is dropped and counted.
        o.push(Kind::Point, b"p4".to_vec());
        o.push(Kind::Alarm, b"a2".to_vec());
        let c = o.counters();
        assert_eq!(
            (c.points_dropped, c.alarms_dropped, c.points_queued_now),
            (1, 2, 3)
        );
        assert!(o.notes.overflow_unlogged);
        assert_eq!(
            hand_all(&mut o),
            [
                (Kind::Point, "p1".into()),
                (Kind::Point, "p2".into()),
                (Kind::Point, "p3".into())
            ]
        );
    }

    #[test]
    fn points_and_alarms_go_out_in_the_order_they_came() {
        let mut o = outbox(10, Duration::ZERO);
        o.push(Kind::Point, b"p1".to_vec());
        o.push(Kind::Alarm, b"a1".to_vec());
        o.push(Kind::Point, b"p2".to_vec());
        let kinds: Vec<String> = hand_all(&mut o).into_iter().map(|(_, p)| p).collect();
        assert_eq!(kinds, ["p1", "a1", "p2"]);
    }

    #[test]
    fn a_point_stays_until_its_puback_and_is_requeued_in_order_on_an_error() {
        let mut o = outbox(10, Duration::ZERO);
        for p in ["p1", "p2", "p3", "p4"] {
            o.push(Kind::Point, p.as_bytes().to_vec());
        }
        hand_all(&mut o);
        o.push(Kind::Point, b"p5".to_vec());
        // A QoS 1 write frees no room in the window; its ack does.
        assert!(!o.on_event(&written(1)) && !o.on_event(&written(2)));
        assert!(o.on_event(&acked(1)));
        assert_eq!(o.counters().points_sent, 1);
        // The connection breaks: p2 was written (unacknowledged), p3 drained from rumqttc's
        // channel, p4 still in it (handed after the drain), and p3's write event buffered.
        o.on_disconnect([written(3)], VecDeque::from([publish(), publish()]));
        assert!(!o.connected);
        assert_eq!(payloads(&o.points), ["p2", "p3", "p5"]);
        assert_eq!(payloads(&o.handed), ["p4"]);
        let c = o.counters();
        assert_eq!(
            (c.points_requeued, c.points_queued_now, c.points_sent),
            (2, 4, 1)
        );
        // Next connection: p4 (in the channel) is written first, then the online status and
        // the requeued points.
        o.on_connected();
        let next = hand_all(&mut o);
        assert_eq!(next[0].0, Kind::Status);
        assert_eq!(
            next[1..]
                .iter()
                .map(|(_, p)| p.as_str())
                .collect::<Vec<_>>(),
            ["p2", "p3", "p5"]
        );
        for pkid in 4..8 {
            o.on_event(&written(pkid));
        }
        o.on_event(&written(8));
        for pkid in 4..9 {
            o.on_event(&acked(pkid));
        }
        let c = o.counters();
        assert_eq!(
            (c.points_sent, c.points_queued_now, c.statuses_sent),
            (5, 0, 1)
        );
    }

    #[test]
    fn a_collided_publish_is_tracked_and_requeued() {
        let mut o = outbox(10, Duration::ZERO);
        o.push(Kind::Point, b"p1".to_vec());
        o.push(Kind::Point, b"p2".to_vec());
        hand_all(&mut o);
        o.on_event(&written(1));
        o.on_event(&Event::Outgoing(Outgoing::AwaitAck(1)));
        assert_eq!(
            o.collided.as_ref().map(|m| m.payload.clone()),
            Some(b"p2".to_vec())
        );
        o.on_disconnect([], VecDeque::from([publish()]));
        assert_eq!(payloads(&o.points), ["p1", "p2"]);
        assert!(o.handed.is_empty() && o.collided.is_none());
    }

    #[test]
    fn cycles_are_rate_limited_with_the_newest_winning() {
        let mut o = outbox(10, Duration::from_secs(1));
        let t0 = Instant::now();
        o.push(Kind::Cycle, b"c1".to_vec());
        assert!(matches!(
            o.next(t0),
            Next::Send(Msg {
                kind: Kind::Cycle,
                ..
            })
        ));
        o.push(Kind::Cycle, b"c2".to_vec());
        o.push(Kind::Cycle, b"c3".to_vec());
        assert_eq!(
            o.next(t0 + Duration::from_millis(10)),
            Next::At(t0 + Duration::from_secs(1))
        );
        match o.next(t0 + Duration::from_secs(1)) {
            Next::Send(m) => assert_eq!(m.payload, b"c3"),
            other => panic!("{other:?}"),
        }
        assert_eq!(o.counters().cycles_skipped_rate, 1);
    }

    #[test]
    fn cycles_while_disconnected_are_dropped_and_counted() {
        let mut o = outbox(10, Duration::ZERO);
        o.push(Kind::Cycle, b"c1".to_vec());
        o.on_disconnect([], VecDeque::new());
        o.push(Kind::Cycle, b"c2".to_vec());
        assert_eq!(o.counters().cycles_dropped_disconnected, 2);
        assert!(o.cycles.is_empty());
    }

    #[test]
    fn the_newest_status_replaces_an_unsent_one_and_rides_in_the_online_message() {
        let mut o = Outbox::new(&spec());
        o.push(Kind::Status, br#"{"n":1}"#.to_vec());
        o.push(Kind::Status, br#"{"n":2}"#.to_vec());
        o.on_connected();
        let sent = hand_all(&mut o);
        assert_eq!(
            sent,
            [(
                Kind::Status,
                r#"{"state":"online","client_id":"frictiond-rig1","status":{"n":2}}"#.into()
            )]
        );
    }

    #[test]
    fn stopping_sends_the_offline_status_after_the_queued_points() {
        let mut o = outbox(10, Duration::ZERO);
        o.push(Kind::Point, b"p1".to_vec());
        o.request_offline();
        o.push(Kind::Status, b"{}".to_vec());
        let sent = hand_all(&mut o);
        assert_eq!(
            sent,
            [
                (Kind::Point, "p1".into()),
                (Kind::Offline, r#"{"state":"offline"}"#.into())
            ]
        );
        o.on_event(&written(1));
        o.on_event(&written(2));
        o.on_event(&acked(1));
        assert_eq!(o.offline, Offline::Handed);
        o.on_event(&acked(2));
        assert_eq!(o.offline, Offline::Acked);
    }

    #[test]
    fn refused_values_are_counted_as_dropped() {
        let mut o = outbox(10, Duration::ZERO);
        let big = "x".repeat(MAX_PAYLOAD + 1);
        let why = encode(&big).unwrap_err();
        assert!(matches!(why, Rejected::TooLarge(_)));
        o.reject(Kind::Point, why);
        let c = o.counters();
        assert_eq!(
            (c.points_dropped, c.payloads_rejected, c.points_queued_now),
            (1, 1, 0)
        );
    }
}

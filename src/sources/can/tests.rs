//! Tests of what runs on a machine without kernel CAN: the in-process bus, the source loop on
//! it, error classification and the kernel frame layout. The kernel sockets themselves are
//! tested in a qemu guest (`tests/vcan.rs`).

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;

use super::kernel::{decode_frame, encode_frame};
use super::*;
use crate::can_codec::error_class::{classify_error, err};
use crate::record::Record;

fn frame(id: u32, flags: u8, data: &[u8]) -> CanFrame {
    CanFrame {
        interface: String::new(),
        id,
        flags,
        data: data.to_vec(),
        t_ns: 0,
        hw_t_ns: None,
    }
}

/// A guard against a hang, not a timing assertion.
const PATIENCE: Duration = Duration::from_secs(20);

async fn next<T>(rx: &mut mpsc::UnboundedReceiver<T>) -> T {
    tokio::time::timeout(PATIENCE, rx.recv())
        .await
        .expect("nothing arrived")
        .expect("the channel closed")
}

#[tokio::test]
async fn in_process_bus_fans_out_with_stamps_and_fd_flags() {
    let port = CanPort::InProcess(InProcessBus::new("sim0"));
    assert_eq!(port.interface(), "sim0");
    assert!(port.is_up());
    let mut a = port.open_rx().await.unwrap();
    let mut b = port.open_rx().await.unwrap();
    let mut tx = port.open_tx().await.unwrap();
    let sent = [
        frame(0x123, 0, &[0xDE, 0xAD, 0xBE, 0xEF]),
        frame(0x1234_5678, can_flag::EXTENDED, &[1, 2]),
        frame(0x7FF, can_flag::RTR, &[]),
        frame(0x456, can_flag::FD | can_flag::BRS, &[7; 64]),
        frame(0x457, can_flag::FD | can_flag::ESI, &[1; 12]),
        frame(err::BUSOFF, can_flag::ERROR, &[0; 8]),
        // A sender's hardware stamp (the simulated adapter's clock) reaches the receivers.
        CanFrame {
            hw_t_ns: Some(1_234_567_890),
            ..frame(0x124, 0, &[1])
        },
    ];
    let before = realtime_now_ns();
    for f in &sent {
        tx.send(f).await.unwrap();
    }
    let after = realtime_now_ns();
    for rx in [&mut a, &mut b] {
        assert_eq!(rx.interface(), "sim0");
        for f in &sent {
            let got = rx.recv().await.unwrap();
            assert_eq!(got.interface, "sim0");
            assert_eq!((got.id, got.flags, &got.data), (f.id, f.flags, &f.data));
            assert!(got.t_ns >= before && got.t_ns <= after, "stamp {got:?}");
            assert_eq!(got.hw_t_ns, f.hw_t_ns);
        }
        assert_eq!(rx.lagged(), 0);
        assert_eq!(rx.rx_overflow(), 0);
    }
}

#[tokio::test]
async fn in_process_receiver_that_lags_is_counted_and_never_blocks_the_sender() {
    let bus = InProcessBus::with_capacity("sim0", 4);
    let port = CanPort::InProcess(bus);
    let mut rx = port.open_rx().await.unwrap();
    let mut tx = port.open_tx().await.unwrap();
    for i in 0..10u8 {
        tx.send(&frame(0x100 + u32::from(i), 0, &[i]))
            .await
            .unwrap();
    }
    let first = rx.recv().await.unwrap();
    assert_eq!(rx.lagged(), 6);
    assert_eq!(first.data, [6]);
    for i in 7..10u8 {
        assert_eq!(rx.recv().await.unwrap().data, [i]);
    }
    assert_eq!(rx.lagged(), 6);
}

#[tokio::test]
async fn in_process_bus_refuses_frames_the_wire_cannot_carry() {
    let port = CanPort::InProcess(InProcessBus::new("sim0"));
    let mut tx = port.open_tx().await.unwrap();
    for bad in [
        frame(0x123, 0, &[0; 9]),
        frame(0x123, can_flag::FD, &[0; 9]),
        frame(0x123, can_flag::FD | can_flag::RTR, &[]),
        frame(0x800, 0, &[]),
        frame(0x2000_0000, can_flag::EXTENDED, &[]),
        frame(0x123, can_flag::BRS, &[]),
    ] {
        let e = tx.send(&bad).await.unwrap_err();
        assert!(matches!(e, CanError::InvalidFrame { .. }), "{bad:?}: {e}");
        assert!(e.to_string().starts_with("sim0: invalid CAN frame"), "{e}");
    }
}

#[tokio::test]
async fn in_process_bus_down_and_up_behaves_like_a_kernel_interface() {
    let bus = InProcessBus::new("sim0");
    let port = CanPort::InProcess(bus.clone());
    let mut rx = port.open_rx().await.unwrap();
    let mut tx = port.open_tx().await.unwrap();
    bus.set_up(false);
    assert!(!port.is_up());
    assert!(rx.recv().await.unwrap_err().is_link_loss());
    assert!(port.open_rx().await.unwrap_err().is_link_loss());
    assert!(tx.send(&frame(1, 0, &[])).await.unwrap_err().is_link_loss());
    bus.set_up(true);
    tx.send(&frame(2, 0, &[])).await.unwrap();
    // The old receiver stays subscribed, like a bound socket does.
    assert_eq!(rx.recv().await.unwrap().id, 2);
}

#[tokio::test]
async fn source_loop_passes_frames_counts_errors_and_survives_the_link() {
    let bus = InProcessBus::new("sim0");
    let port = CanPort::InProcess(bus.clone());
    let counters = Arc::new(CanSourceCounters::default());
    let (rec_tx, mut records) = mpsc::unbounded_channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let source = tokio::spawn(run_can_source(
        port.clone(),
        counters.clone(),
        move |r| rec_tx.send(r).unwrap(),
        async move {
            let _ = stop_rx.await;
        },
    ));
    // The source opens its receiver asynchronously: send until the first frame arrives.
    let mut tx = port.open_tx().await.unwrap();
    loop {
        tx.send(&frame(0x001, 0, &[])).await.unwrap();
        match tokio::time::timeout(Duration::from_millis(20), records.recv()).await {
            Ok(Some(Record::Can(f))) if f.id == 0x001 => break,
            Ok(other) => panic!("unexpected {other:?}"),
            Err(_) => {}
        }
    }
    let probes = counters.snapshot().frames;
    tx.send(&frame(err::BUSOFF, can_flag::ERROR, &[0; 8]))
        .await
        .unwrap();
    tx.send(&frame(
        err::CRTL,
        can_flag::ERROR,
        &[0, err::CRTL_RX_PASSIVE, 0, 0, 0, 0, 0, 0],
    ))
    .await
    .unwrap();
    tx.send(&frame(
        err::CRTL | err::CNT,
        can_flag::ERROR,
        &[0, err::CRTL_TX_WARNING, 0, 0, 0, 0, 97, 3],
    ))
    .await
    .unwrap();
    tx.send(&frame(0x10, can_flag::FD, &[5; 16])).await.unwrap();
    for _ in 0..4 {
        assert!(matches!(next(&mut records).await, Record::Can(_)));
    }
    let c = counters.snapshot();
    assert_eq!(c.frames, probes + 4);
    assert_eq!(
        (c.error_frames, c.bus_off, c.error_passive, c.error_warning),
        (3, 1, 1, 1)
    );
    assert_eq!(c.fd_frames, 1);

    bus.set_up(false);
    match next(&mut records).await {
        Record::Event(e) => {
            assert_eq!(e.kind, EVENT_LINK_DOWN);
            assert!(e.text.starts_with("sim0: "), "{}", e.text);
        }
        other => panic!("expected can_link_down, got {other:?}"),
    }
    bus.set_up(true);
    match next(&mut records).await {
        Record::Event(e) => {
            assert_eq!(e.kind, EVENT_LINK_UP);
            assert!(e.text.starts_with("sim0: up again"), "{}", e.text);
        }
        other => panic!("expected can_link_up, got {other:?}"),
    }
    // The source reports the link up only once its new receiver is open, so this frame
    // reaches it.
    tx.send(&frame(0x42, 0, &[4, 2])).await.unwrap();
    match next(&mut records).await {
        Record::Can(f) => assert_eq!((f.id, f.data), (0x42, vec![4, 2])),
        other => panic!("expected the frame after the link came back, got {other:?}"),
    }
    let c = counters.snapshot();
    assert_eq!((c.link_down, c.link_up), (1, 1));
    assert!(c.reopen_attempts >= 1);
    stop_tx.send(()).unwrap();
    source.await.unwrap().unwrap();
}

#[tokio::test]
async fn source_loop_waits_for_a_bus_that_is_down_at_the_start() {
    let bus = InProcessBus::new("sim1");
    bus.set_up(false);
    let port = CanPort::InProcess(bus.clone());
    let counters = Arc::new(CanSourceCounters::default());
    let (rec_tx, mut records) = mpsc::unbounded_channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let source = tokio::spawn(run_can_source(
        port,
        counters.clone(),
        move |r| rec_tx.send(r).unwrap(),
        async move {
            let _ = stop_rx.await;
        },
    ));
    match next(&mut records).await {
        Record::Event(e) => assert_eq!(e.kind, EVENT_LINK_DOWN),
        other => panic!("expected can_link_down, got {other:?}"),
    }
    bus.set_up(true);
    match next(&mut records).await {
        Record::Event(e) => assert_eq!(e.kind, EVENT_LINK_UP),
        other => panic!("expected can_link_up, got {other:?}"),
    }
    stop_tx.send(()).unwrap();
    source.await.unwrap().unwrap();
    assert_eq!(counters.snapshot().link_up, 1);
}

#[test]
fn classify_error_reads_the_classes_and_controller_state() {
    let bus_off = classify_error(&frame(err::BUSOFF, can_flag::ERROR, &[0; 8]));
    assert!(bus_off.is_bus_off() && !bus_off.is_error_passive() && !bus_off.is_none());
    assert_eq!(bus_off.names(), ["bus_off"]);

    let passive = classify_error(&frame(
        err::CRTL,
        can_flag::ERROR,
        &[0, err::CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0],
    ));
    assert!(passive.is_error_passive() && !passive.is_bus_off() && !passive.is_error_warning());
    assert_eq!(passive.names(), ["controller", "tx_passive"]);

    let warning = classify_error(&frame(
        err::CRTL | err::CNT | err::PROT | err::TRX,
        can_flag::ERROR,
        &[
            0,
            err::CRTL_RX_WARNING | err::CRTL_RX_OVERFLOW,
            0x08,
            0x19,
            0x04,
            0,
            99,
            101,
        ],
    ));
    assert!(warning.is_error_warning() && warning.is_controller_overflow());
    assert_eq!(warning.error_counters, Some((99, 101)));
    assert_eq!(warning.protocol, Some((0x08, 0x19)));
    assert_eq!(warning.transceiver, Some(0x04));

    // Controller bits count only with the controller class; short frames read as zeros.
    let no_crtl = classify_error(&frame(err::ACK, can_flag::ERROR, &[0, 0xFF]));
    assert!(!no_crtl.is_error_passive());
    assert_eq!(no_crtl.names(), ["no_ack"]);
    let short = classify_error(&frame(err::CRTL | err::RESTARTED, can_flag::ERROR, &[]));
    assert!(short.is_restarted() && short.controller == 0);

    // A data frame is no error, whatever its id.
    assert!(classify_error(&frame(err::BUSOFF, 0, &[0; 8])).is_none());
}

#[test]
fn kernel_frame_layout_round_trips() {
    let cases = [
        frame(0x123, 0, &[0xDE, 0xAD, 0xBE, 0xEF]),
        frame(0x000, 0, &[]),
        frame(0x1FFF_FFFF, can_flag::EXTENDED, &[1, 2, 3, 4, 5, 6, 7, 8]),
        frame(0x7FF, can_flag::RTR, &[]),
        frame(0x1234, can_flag::EXTENDED | can_flag::RTR, &[]),
        frame(0x456, can_flag::FD, &[9; 64]),
        frame(
            0x456,
            can_flag::FD | can_flag::BRS | can_flag::ESI,
            &[1; 20],
        ),
        frame(
            err::BUSOFF | err::CRTL,
            can_flag::ERROR,
            &[0, 0x10, 0, 0, 0, 0, 0, 0],
        ),
    ];
    for f in &cases {
        let mut buf = [0u8; 72];
        let len = encode_frame("vcan0", f, &mut buf).unwrap();
        assert_eq!(len, if f.flags & can_flag::FD != 0 { 72 } else { 16 });
        let back = decode_frame(&buf[..len], len, "vcan0", 17, Some(5)).unwrap();
        assert_eq!(
            back,
            CanFrame {
                interface: "vcan0".into(),
                t_ns: 17,
                hw_t_ns: Some(5),
                ..f.clone()
            }
        );
    }
    // The wire words the kernel expects.
    let mut buf = [0u8; 72];
    encode_frame("vcan0", &frame(0x40, can_flag::ERROR, &[0; 8]), &mut buf).unwrap();
    assert_eq!(
        u32::from_ne_bytes(buf[..4].try_into().unwrap()),
        0x2000_0040
    );
    encode_frame("vcan0", &frame(0x12345, can_flag::EXTENDED, &[]), &mut buf).unwrap();
    assert_eq!(
        u32::from_ne_bytes(buf[..4].try_into().unwrap()),
        0x8001_2345
    );
    encode_frame(
        "vcan0",
        &frame(0x1, can_flag::FD | can_flag::BRS, &[0; 8]),
        &mut buf,
    )
    .unwrap();
    assert_eq!(buf[5], 0x05, "FDF and BRS");
    assert_eq!(
        split_wire_id(0xC000_0123),
        (0x123, can_flag::EXTENDED | can_flag::RTR)
    );
    assert_eq!(split_wire_id(0x2000_0004), (0x4, can_flag::ERROR));
    assert_eq!(
        split_wire_id(0x0000_F123),
        (0x123, 0),
        "bits above 11 are masked"
    );
}

#[test]
fn kernel_frame_of_an_unexpected_size_is_malformed_not_a_panic() {
    for len in [0, 8, 15, 17, 71, 73, 2048] {
        let buf = [0xFFu8; 72];
        let e = decode_frame(&buf[..len.min(72)], len, "vcan0", 0, None).unwrap_err();
        assert!(matches!(e, CanError::InvalidFrame { .. }), "{len}: {e}");
    }
    // A length byte beyond the frame's capacity is clamped, not trusted.
    let mut buf = [0u8; 72];
    buf[4] = 200;
    assert_eq!(
        decode_frame(&buf[..16], 16, "vcan0", 0, None)
            .unwrap()
            .data
            .len(),
        8
    );
    assert_eq!(
        decode_frame(&buf, 72, "vcan0", 0, None).unwrap().data.len(),
        64
    );
}

#[test]
fn fd_lengths() {
    let valid: Vec<usize> = (0..=64).filter(|&n| is_fd_length(n)).collect();
    assert_eq!(
        valid,
        [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]
    );
}

#[test]
fn interfaces_of_this_machine() {
    assert!(interface_exists("lo"));
    assert!(interface_is_up("lo"));
    for name in [
        "frictiond-no0",
        "",
        "a\0b",
        "a-name-much-too-long-for-linux",
    ] {
        assert!(!interface_exists(name), "{name:?}");
        assert!(!interface_is_up(name), "{name:?}");
    }
}

/// This machine's kernel refuses AF_CAN (tests/vcan.rs checks the opposite in the guest). Where
/// a kernel has CAN, opening an absent interface is a lost link instead.
#[tokio::test]
async fn a_kernel_port_without_kernel_can_is_fatal() {
    let port = CanPort::kernel("vcan0");
    if kernel_can_available() {
        let e = CanPort::kernel("frictiond-no0")
            .open_rx()
            .await
            .err()
            .unwrap();
        assert!(e.is_link_loss(), "{e}");
    } else {
        let e = port.open_rx().await.err().unwrap();
        assert!(
            matches!(e, CanError::Unsupported { .. }) && e.is_fatal(),
            "{e}"
        );
        let e = port.open_tx().await.err().unwrap();
        assert!(e.is_fatal(), "{e}");
        let counters = Arc::new(CanSourceCounters::default());
        let e = run_can_source(port, counters, |_| {}, std::future::pending())
            .await
            .unwrap_err();
        assert!(e.is_fatal(), "{e}");
    }
}

#[test]
fn this_host_has_no_kernel_can() {
    // The development and CI machines' own kernel refuses AF_CAN; the
    // guest test asserts the opposite inside qemu.
    assert!(!kernel_can_available());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn source_loop_counts_what_a_lagging_in_process_receiver_missed() {
    let port = CanPort::InProcess(InProcessBus::with_capacity("sim2", 4));
    let counters = Arc::new(CanSourceCounters::default());
    // The sink blocks on the first frame until the test has sent ten more, so the source's
    // receiver falls behind the bus by six frames.
    let (first_tx, mut first_rx) = mpsc::unbounded_channel::<()>();
    let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
    let (rec_tx, mut records) = mpsc::unbounded_channel();
    let mut blocked = false;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let source = tokio::spawn(run_can_source(
        port.clone(),
        counters.clone(),
        move |r| {
            if !blocked {
                blocked = true;
                first_tx.send(()).unwrap();
                go_rx.recv().unwrap();
            }
            rec_tx.send(r).unwrap();
        },
        async move {
            let _ = stop_rx.await;
        },
    ));
    let mut tx = port.open_tx().await.unwrap();
    // Send the first frame once the source's receiver is subscribed.
    while port_receivers(&port) == 0 {
        tokio::task::yield_now().await;
    }
    tx.send(&frame(0x100, 0, &[0])).await.unwrap();
    tokio::time::timeout(PATIENCE, first_rx.recv())
        .await
        .unwrap()
        .unwrap();
    for i in 1..=10u8 {
        tx.send(&frame(0x100, 0, &[i])).await.unwrap();
    }
    go_tx.send(()).unwrap();
    let mut got = Vec::new();
    while got.len() < 5 {
        match next(&mut records).await {
            Record::Can(f) => got.push(f.data[0]),
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(got, [0, 7, 8, 9, 10]);
    let c = counters.snapshot();
    assert_eq!((c.frames, c.lagged), (5, 6));
    stop_tx.send(()).unwrap();
    source.await.unwrap().unwrap();
}

fn port_receivers(port: &CanPort) -> usize {
    match port {
        CanPort::InProcess(bus) => bus.receiver_count(),
        CanPort::Kernel { .. } => unreachable!("an in-process port"),
    }
}

//! The FRI 1.x codec against the facts doc: sizes, constants, field offsets, round trips,
//! and every malformed datagram rejected with a counted, clear error — never a panic.

use proptest::prelude::*;
use reblend_lwr::fri::*;

fn f32_at(b: &[u8], off: usize) -> f32 {
    f32::from_le_bytes(b[off..off + 4].try_into().unwrap())
}
fn u16_at(b: &[u8], off: usize) -> u16 {
    u16::from_le_bytes(b[off..off + 2].try_into().unwrap())
}

#[test]
fn sizes_and_constants_match_the_facts() {
    assert_eq!((MSR_SIZE, CMD_SIZE), (916, 376));
    assert_eq!(
        (
            HEADER_SIZE,
            KRL_DATA_SIZE,
            INTF_STATISTICS_SIZE,
            INTF_STATE_SIZE,
            ROBOT_STATE_SIZE,
            ROBOT_DATA_SIZE,
            ROBOT_COMMAND_SIZE
        ),
        (8, 132, 20, 40, 36, 700, 236)
    );
    assert_eq!((MSR_DATAGRAM_ID, CMD_DATAGRAM_ID, DEFAULT_PORT), (0x2006, 0x1005, 49938));
    assert_eq!((JOINTS, USER_SIZE, CART_FRM_DIM, CART_VEC, MAJOR_VERSION, SUB_VERSION), (7, 16, 12, 6, 1, 0));
    assert_eq!(
        (
            flags::JNTPOS,
            flags::JNTTRQ,
            flags::JNTSTIFF,
            flags::JNTDAMP,
            flags::CARTPOS,
            flags::TCPFT,
            flags::CARTSTIFF,
            flags::CARTDAMP
        ),
        (0x1, 0x4, 0x10, 0x20, 0x100, 0x400, 0x1000, 0x2000)
    );
    // S1's self-test: 0x40490FDB is π, on the wire DB 0F 49 40.
    assert_eq!(f32::from_bits(0x4049_0FDB), std::f32::consts::PI);
    assert_eq!(std::f32::consts::PI.to_le_bytes(), [0xDB, 0x0F, 0x49, 0x40]);
}

#[test]
fn fields_sit_at_the_documented_offsets() {
    let mut m = Msr { header: Header { send_seq: 0x1234, refl_seq: 0xBEEF }, ..Default::default() };
    m.krl.real[0] = 1.5;
    m.krl.bools = 0xA5A5;
    m.timestamp = 2.5;
    m.state = FriState::Cmd;
    m.quality = Quality::Ok;
    m.stat.answer_rate = 0.75;
    m.stat.miss_counter = 77;
    m.power = 0x7F;
    m.msr_jnt_pos[0] = 0.125;
    m.msr_cart_pos[3] = 0.25;
    m.cmd_jnt_pos[6] = -0.5;
    m.jacobian[41] = 9.0;
    m.mass_matrix[0] = 3.0;
    m.gravity[6] = -7.0;
    let mut b = [0u8; MSR_SIZE];
    m.encode(&mut b);
    assert_eq!((u16_at(&b, 0), u16_at(&b, 2), u16_at(&b, 4), u16_at(&b, 6)), (0x1234, 0xBEEF, 916, 0x2006));
    assert_eq!((f32_at(&b, 8), u16_at(&b, 136)), (1.5, 0xA5A5));
    assert_eq!((f32_at(&b, 140), u16_at(&b, 144), u16_at(&b, 146)), (2.5, 2, 2));
    assert_eq!((f32_at(&b, 160), u32::from_le_bytes(b[176..180].try_into().unwrap())), (0.75, 77));
    assert_eq!(u16_at(&b, 180), 0x7F);
    assert_eq!((f32_at(&b, 216), f32_at(&b, 244 + 12), f32_at(&b, 292 + 24)), (0.125, 0.25, -0.5));
    assert_eq!((f32_at(&b, 524 + 41 * 4), f32_at(&b, 692), f32_at(&b, 888 + 24)), (9.0, 3.0, -7.0));

    let mut c = Cmd { cmd_flags: flags::JNTPOS | flags::JNTSTIFF, ..Default::default() };
    c.jnt_pos[0] = 0.5;
    c.cart_pos[0] = 1.0;
    c.jnt_damping[6] = 0.7;
    c.cart_damping[5] = 0.25;
    let mut b = [0u8; CMD_SIZE];
    c.encode(&mut b);
    assert_eq!((u16_at(&b, 4), u16_at(&b, 6)), (376, 0x1005));
    assert_eq!(u32::from_le_bytes(b[140..144].try_into().unwrap()), 0x11);
    assert_eq!((f32_at(&b, 144), f32_at(&b, 172), f32_at(&b, 300 + 24), f32_at(&b, 352 + 20)), (0.5, 1.0, 0.7, 0.25));
}

fn finite() -> impl Strategy<Value = f32> {
    prop_oneof![-1e6f32..1e6f32, Just(0.0f32), Just(-0.0f32), Just(f32::MAX), Just(f32::MIN_POSITIVE)]
}

proptest! {
    #![proptest_config(ProptestConfig {
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::WithSource("regressions"))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn msr_round_trips(seq in any::<(u16, u16)>(), v in proptest::collection::vec(finite(), 175), ints in any::<[i32; 16]>(), bits in any::<u16>(), st in 0u16..3, q in 0u16..4, words in any::<[u16; 4]>(), miss in any::<u32>()) {
        let mut m = Msr { header: Header { send_seq: seq.0, refl_seq: seq.1 }, ..Default::default() };
        m.krl.real.copy_from_slice(&v[..16]);
        m.krl.int = ints;
        m.krl.bools = bits;
        m.state = FriState::from_u16(st).unwrap();
        m.quality = Quality::from_u16(q).unwrap();
        m.timestamp = v[16];
        m.stat.latency = v[17];
        m.stat.miss_counter = miss;
        (m.power, m.control, m.error, m.warning) = (words[0], words[1], words[2], words[3]);
        m.msr_jnt_pos.copy_from_slice(&v[20..27]);
        m.jacobian.copy_from_slice(&v[30..72]);
        m.mass_matrix.copy_from_slice(&v[80..129]);
        m.gravity.copy_from_slice(&v[130..137]);
        let mut b = [0u8; MSR_SIZE];
        m.encode(&mut b);
        prop_assert_eq!(Msr::decode(&b).unwrap(), m);
    }

    #[test]
    fn cmd_round_trips(seq in any::<(u16, u16)>(), v in proptest::collection::vec(finite(), 74), flags_v in any::<u32>()) {
        let mut c = Cmd { header: Header { send_seq: seq.0, refl_seq: seq.1 }, cmd_flags: flags_v, ..Default::default() };
        c.krl.real.copy_from_slice(&v[..16]);
        c.jnt_pos.copy_from_slice(&v[16..23]);
        c.cart_pos.copy_from_slice(&v[23..35]);
        c.jnt_stiffness.copy_from_slice(&v[35..42]);
        c.cart_damping.copy_from_slice(&v[42..48]);
        let mut b = [0u8; CMD_SIZE];
        c.encode(&mut b);
        prop_assert_eq!(Cmd::decode(&b).unwrap(), c);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1200)) {
        let mut counts = RejectCounts::default();
        if let Err(e) = Msr::decode(&bytes) { counts.count(e); }
        if let Err(e) = Cmd::decode(&bytes) { counts.count(e); }
        prop_assert!(counts.total() <= 2);
    }
}

#[test]
fn malformed_datagrams_are_rejected_with_a_counted_reason() {
    let mut counts = RejectCounts::default();
    let mut good = [0u8; MSR_SIZE];
    Msr::default().encode(&mut good);
    assert!(Msr::decode(&good).is_ok());

    let e = Msr::decode(&good[..915]).unwrap_err();
    assert_eq!(e, FriError::WrongSize { got: 915, expected: 916 });
    assert!(e.to_string().contains("915 bytes, expected 916"));
    counts.count(e);
    let mut long = vec![0u8; 917];
    long[..916].copy_from_slice(&good);
    counts.count(Msr::decode(&long).unwrap_err());

    let mut wrong_id = good;
    wrong_id[6..8].copy_from_slice(&CMD_DATAGRAM_ID.to_le_bytes());
    let e = Msr::decode(&wrong_id).unwrap_err();
    assert!(e.to_string().contains("0x1005") && e.to_string().contains("0x2006"), "{e}");
    counts.count(e);

    let mut wrong_size_field = good;
    wrong_size_field[4..6].copy_from_slice(&376u16.to_le_bytes());
    counts.count(Msr::decode(&wrong_size_field).unwrap_err());

    for (off, name) in [(216, "msrJntPos"), (140, "timestamp"), (888, "gravity")] {
        let mut nan = good;
        nan[off..off + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let e = Msr::decode(&nan).unwrap_err();
        assert_eq!(e, FriError::NonFinite { field: name });
        counts.count(e);
    }
    let mut inf = [0u8; CMD_SIZE];
    Cmd::default().encode(&mut inf);
    inf[144..148].copy_from_slice(&f32::INFINITY.to_le_bytes());
    counts.count(Cmd::decode(&inf).unwrap_err());

    let mut bad_state = good;
    bad_state[144..146].copy_from_slice(&9u16.to_le_bytes());
    counts.count(Msr::decode(&bad_state).unwrap_err());

    assert_eq!(counts, RejectCounts { wrong_size: 2, wrong_id: 1, wrong_packet_size: 1, non_finite: 4, bad_enum: 1 });
    // A CMD handed to the MSR decoder: wrong size first.
    let mut cmd = [0u8; CMD_SIZE];
    Cmd::default().encode(&mut cmd);
    assert!(matches!(Msr::decode(&cmd), Err(FriError::WrongSize { .. })));
}

/// reblend's send stamp in the KRL integers survives the wire and is believed only when
/// plausible on this host's clock.
#[test]
fn send_stamps_round_trip_and_implausible_ones_are_no_stamp() {
    let now = reblend_sys::monotonic_ns();
    let mut c = Cmd::default();
    c.krl.set_stamp(now - 250_000);
    let mut buf = [0u8; CMD_SIZE];
    c.encode(&mut buf);
    let d = Cmd::decode(&buf).unwrap();
    assert_eq!(d.krl.stamp(), now - 250_000);
    assert_eq!(d.krl.stamp_age_ns(now), Some(250_000));
    // $FRI_FRM_INT[13..14] (KRL is 1-based): the stamp's two halves, little end first.
    assert_eq!(d.krl.int[STAMP_INT] as u32, (now - 250_000) as u32);
    assert_eq!(d.krl.int[STAMP_INT + 1] as u32, ((now - 250_000) >> 32) as u32);
    assert_eq!(d.krl.int[0], 0, "the command-mode handshake variable is untouched");
    // None, from the future, or older than a second: no stamp.
    let mut k = Krl::default();
    assert_eq!(k.stamp_age_ns(now), None);
    k.set_stamp(now + 1_000);
    assert_eq!(k.stamp_age_ns(now), None);
    k.set_stamp(now - 2_000_000_000);
    assert_eq!(k.stamp_age_ns(now), None);
    // A measurement carries one the same way.
    let mut m = Msr::default();
    m.krl.set_stamp(u64::MAX - 1);
    let mut mb = [0u8; MSR_SIZE];
    m.encode(&mut mb);
    assert_eq!(Msr::decode(&mb).unwrap().krl.stamp(), u64::MAX - 1);
}

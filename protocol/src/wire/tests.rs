//! The wire format: round trips, refused preludes and headers, array bounds.

use super::*;

#[test]
fn a_message_round_trips() {
    let req = Request {
        id: 7,
        command: Command::Start {
            sweep: Some("paper-4".into()),
        },
    };
    let bytes = encode(Kind::Request, &req, &[]);
    let m = read_message(&mut &bytes[..], 0).unwrap().unwrap();
    assert_eq!(m.kind, Kind::Request);
    assert_eq!(m.header_as::<Request>().unwrap(), req);
    assert_eq!(
        serde_json::to_string(&req).unwrap(),
        r#"{"id":7,"cmd":"start","sweep":"paper-4"}"#
    );
}

#[test]
fn a_payload_is_read_into_the_buffer_given_whatever_it_held() {
    let ev = Event::Dropped {
        frames: 1,
        total: 2,
    };
    let long: Vec<u8> = (0..5000u32).map(|i| (i % 251) as u8).collect();
    let short = vec![9u8; 40];
    let mut bytes = encode(Kind::Event, &ev, &long);
    bytes.extend(encode(
        Kind::Event,
        &ev,
        &long.iter().rev().copied().collect::<Vec<_>>(),
    ));
    bytes.extend(encode(Kind::Event, &ev, &short));
    bytes.extend(encode(Kind::Event, &ev, &long));
    let mut r = &bytes[..];
    // A buffer of a capacity no fresh allocation for these messages would have: each
    // message must come back in it.
    let big = 1 << 16;
    let first = read_message_into(&mut r, MAX_PAYLOAD, Vec::with_capacity(big))
        .unwrap()
        .unwrap();
    assert_eq!(first.payload, long);
    assert!(first.payload.capacity() >= big);
    // Same length: every byte rewritten.
    let second = read_message_into(&mut r, MAX_PAYLOAD, first.payload)
        .unwrap()
        .unwrap();
    assert!(second.payload.iter().eq(long.iter().rev()));
    // Shorter, then longer again: exactly the message's bytes, nothing left over.
    let third = read_message_into(&mut r, MAX_PAYLOAD, second.payload)
        .unwrap()
        .unwrap();
    assert_eq!(third.payload, short);
    let fourth = read_message_into(&mut r, MAX_PAYLOAD, third.payload)
        .unwrap()
        .unwrap();
    assert_eq!(fourth.payload, long);
    assert!(fourth.payload.capacity() >= big);
    assert_eq!(fourth.header_as::<Event>().unwrap(), ev);
    assert!(read_message_into(&mut r, MAX_PAYLOAD, fourth.payload)
        .unwrap()
        .is_none());
}

#[test]
fn garbage_and_oversized_preludes_are_refused_before_allocation() {
    let mut b = [0u8; PRELUDE_LEN];
    b[..4].copy_from_slice(b"GET ");
    assert!(matches!(Prelude::parse(&b, 0), Err(WireError::Magic(_))));
    assert_eq!(
        WireError::Magic(*b"GET ").to_string(),
        "not a pptof message (the first bytes are \"GET \", not \"PPTF\")"
    );
    assert_eq!(
        WireError::Magic([0x16, 0x03, 0x01, 0x00]).to_string(),
        "not a pptof message (the first bytes are 0x16 0x03 0x01 0x00, not \"PPTF\")"
    );
    let mut p = Prelude {
        kind: Kind::Request,
        header_len: MAX_HEADER + 1,
        payload_len: 0,
    }
    .to_bytes();
    assert!(matches!(
        Prelude::parse(&p, 0),
        Err(WireError::TooLarge { what: "header", .. })
    ));
    p = Prelude {
        kind: Kind::Request,
        header_len: 2,
        payload_len: 1,
    }
    .to_bytes();
    assert!(matches!(
        Prelude::parse(&p, 0),
        Err(WireError::TooLarge {
            what: "payload",
            ..
        })
    ));
    p[5] = 99;
    assert!(matches!(Prelude::parse(&p, 0), Err(WireError::Kind(99))));
    p[4] = 2;
    assert!(matches!(Prelude::parse(&p, 0), Err(WireError::Version(2))));
}

#[test]
fn headers_with_a_repeated_key_are_refused_at_any_depth() {
    let ok = br#"{"id":1,"cmd":"subscribe","outputs":["path",{"a":1.5,"b":null}]}"#;
    let v = parse_header(ok).unwrap();
    assert_eq!(v, serde_json::from_slice::<serde_json::Value>(ok).unwrap());
    for bad in [
        &br#"{"cmd":"status","cmd":"stop"}"#[..],
        br#"{"id":1,"x":{"k":1,"k":2}}"#,
        br#"{"id":1,"x":[{"k":1,"k":2}]}"#,
    ] {
        let e = parse_header(bad).unwrap_err().to_string();
        assert!(e.contains("duplicate key"), "{e}");
    }
}

#[test]
fn nonzero_reserved_bytes_are_refused() {
    let mut p = Prelude {
        kind: Kind::Request,
        header_len: 2,
        payload_len: 0,
    }
    .to_bytes();
    assert!(Prelude::parse(&p, 0).is_ok());
    for (i, v) in [(6, 1u8), (7, 0x80)] {
        p[i] = v;
        let e = Prelude::parse(&p, 0).unwrap_err();
        assert_eq!(e.kind(), "reserved");
        assert!(e.to_string().contains("must be 0"), "{e}");
        p[i] = 0;
    }
}

#[test]
fn array_slices_are_checked_against_their_shape() {
    let a = ArrayInfo {
        name: "depth".into(),
        dtype: DTYPE_F32.into(),
        shape: vec![2, 2],
        offset: 4,
        bytes: 16,
    };
    let payload: Vec<u8> = (0..20).collect();
    assert_eq!(a.slice(&payload).unwrap().len(), 16);
    assert!(a.slice(&payload[..19]).is_err());
    let wrong = ArrayInfo { bytes: 12, ..a };
    assert!(wrong.slice(&payload).is_err());
}

#[test]
fn unknown_commands_and_fields_are_errors() {
    let v = serde_json::json!({"id": 1, "cmd": "reboot"});
    assert!(Request::parse(v).is_err());
    let v = serde_json::json!({"id": 1, "cmd": "stop", "now": true});
    assert!(Request::parse(v).unwrap_err().contains("`now`"));
    let v = serde_json::json!({"id": 1, "cmd": "start", "sweep": "a", "x": 1});
    assert!(Request::parse(v).is_err());
    let v = serde_json::json!({"cmd": "stop"});
    assert!(Request::parse(v).is_err());
    let v = serde_json::json!({"id": 3, "cmd": "set_exposure", "exposure_us": 100});
    assert_eq!(
        Request::parse(v).unwrap().command,
        Command::SetExposure { exposure_us: 100 }
    );
}

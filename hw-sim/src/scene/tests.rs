//! Scene files: defaults, and errors that name the file, the line, the key and the range.

use super::*;

const MINIMAL: &str = r#"
[source]
kind = "openvlc"

[emitter]
position_m = [0.05, 0.473, 0.563]

[camera]
position_m = [0.07, 0.215, 0.60]
look_at_m = [0.07, 0.215, 0.85]

[[object]]
kind = "plane"
point_m = [0, 0, 1.0]
normal = [0, 0, -1]
"#;

#[test]
fn minimal_scene_takes_the_documented_defaults() {
    let s = SceneConfig::parse(MINIMAL, Path::new("m.toml")).unwrap();
    assert_eq!(s.camera.width, 640);
    assert_eq!(s.camera.height, 240);
    assert_eq!(s.camera.focal_length_m, 0.025);
    assert_eq!(s.sensor.adc_bits, 12);
    assert_eq!(s.reference.threshold_v, 0.0);
    assert_eq!(s.camera().principal_point, (320.0, 120.0));
    assert_eq!(s.rpd_position(), s.camera.position_m);
}

#[test]
fn unknown_key_names_file_line_and_allowed_keys() {
    let text = MINIMAL.replace("look_at_m", "look_at_m = [0.07, 0.215, 0.85]\nzoom = 2\n#");
    let e = SceneConfig::parse(&text, Path::new("bad.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("bad.toml: line 11"), "{e}");
    assert!(
        e.contains("unknown field `zoom`") && e.contains("focal_length_m"),
        "{e}"
    );
}

#[test]
fn out_of_range_value_names_line_key_and_range() {
    let text = MINIMAL.replace("[camera]", "[reference]\nthreshold_v = 2.0\n\n[camera]");
    let e = SceneConfig::parse(&text, Path::new("t.toml")).unwrap_err();
    assert_eq!(e.kind(), "invalid");
    let e = e.to_string();
    assert!(
        e.starts_with("t.toml:9: `reference.threshold_v` = 2"),
        "{e}"
    );
    assert!(e.contains("[-1.5e0, 1.5e0]"), "{e}");
}

#[test]
fn integer_keys_outside_their_range_name_line_key_and_range() {
    let cases = [
        (
            "[camera]",
            "[camera]\nwidth = 0",
            "width",
            "camera.width",
            "[1, 8192]",
        ),
        (
            "[camera]",
            "[camera]\nwidth = 8193",
            "width",
            "camera.width",
            "[1, 8192]",
        ),
        (
            "kind = \"openvlc\"",
            "kind = \"openvlc\"\nbits = 7",
            "bits",
            "source.bits",
            "[8, 1000000]",
        ),
        (
            "[camera]",
            "[sensor]\nadc_bits = 17\n\n[camera]",
            "adc_bits",
            "sensor.adc_bits",
            "[1, 16]",
        ),
    ];
    for (from, to, key, full, allowed) in cases {
        let text = MINIMAL.replace(from, to);
        let line = 1 + text.lines().position(|l| l.starts_with(key)).unwrap();
        let e = SceneConfig::parse(&text, Path::new("i.toml")).unwrap_err();
        assert_eq!(e.kind(), "invalid");
        let e = e.to_string();
        assert!(e.starts_with(&format!("i.toml:{line}: `{full}` = ")), "{e}");
        assert!(e.contains(&format!("an integer in {allowed}")), "{e}");
    }
    // The ends of each range are allowed.
    for (from, to) in [
        ("[camera]", "[camera]\nwidth = 1\nheight = 1"),
        ("kind = \"openvlc\"", "kind = \"openvlc\"\nbits = 8"),
        ("[camera]", "[sensor]\nadc_bits = 16\n\n[camera]"),
    ] {
        let text = MINIMAL.replace(from, to);
        SceneConfig::parse(&text, Path::new("i.toml")).unwrap();
    }
}

#[test]
fn errors_in_arrays_of_tables_point_at_the_right_entry() {
    let text = format!(
        "{MINIMAL}\n[[object]]\nkind = \"plane\"\npoint_m = [0, 0, 2.0]\nnormal = [0, 0, 0]\n"
    );
    let e = SceneConfig::parse(&text, Path::new("o.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("o.toml:20: `object.normal`"), "{e}");
}

#[test]
fn source_keys_must_match_the_kind() {
    let text = MINIMAL.replace("kind = \"openvlc\"", "kind = \"openvlc\"\ncarrier_hz = 5e7");
    let e = SceneConfig::parse(&text, Path::new("k.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("source.carrier_hz") && e.contains("lifimax"),
        "{e}"
    );
    let text = MINIMAL.replace("kind = \"openvlc\"", "kind = \"csv\"");
    let e = SceneConfig::parse(&text, Path::new("k.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("source.path") && e.contains("required"), "{e}");
}

/// Keys in range whose product is not: a period of 1e6 bits at 1000 samples each would be
/// 8 GB of samples and several times that in the correlation's FFTs. Refused at the line
/// of the key that made it so, with the product and the limit.
#[test]
fn a_waveform_too_long_to_hold_is_refused_before_anything_is_allocated() {
    let text = MINIMAL.replace("kind = \"openvlc\"", "kind = \"openvlc\"\nbits = 1000000");
    let e = SceneConfig::parse(&text, Path::new("w.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("w.toml:4: `source.bits` = samples_per_bit x bits = 1000000000"),
        "{e}"
    );
    assert!(
        e.contains(&format!("at most {}", validate::MAX_PERIOD_SAMPLES)),
        "{e}"
    );
    let lifi = MINIMAL.replace(
        "kind = \"openvlc\"",
        "kind = \"lifimax\"\nsamples_per_symbol = 100000",
    );
    let e = SceneConfig::parse(&lifi, Path::new("l.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("samples_per_symbol x symbols = 204800000"),
        "{e}"
    );
    // Up to the limit is accepted: 8192 bits of 1024 samples.
    let ok = MINIMAL.replace(
        "kind = \"openvlc\"",
        "kind = \"openvlc\"\nbits = 8192\nsamples_per_bit = 1024",
    );
    assert!(SceneConfig::parse(&ok, Path::new("ok.toml")).is_ok());
}

#[test]
fn a_camera_too_large_to_trace_is_refused() {
    let big = MINIMAL.replace("[camera]", "[camera]\nwidth = 4096\nheight = 4096");
    let e = SceneConfig::parse(&big, Path::new("c.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("width x height = 16777216 pixels"), "{e}");
    assert!(
        e.contains(&format!("at most {} pixels", validate::MAX_PIXELS)),
        "{e}"
    );
    let rays = MINIMAL.replace(
        "[camera]",
        "[camera]\nwidth = 2048\nheight = 2048\nsubpixels = 8",
    );
    let e = SceneConfig::parse(&rays, Path::new("r.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("r.toml:11: `camera.subpixels` = 8 (268435456 sub-rays)"),
        "{e}"
    );
    let ok = MINIMAL.replace(
        "[camera]",
        "[camera]\nwidth = 640\nheight = 240\nsubpixels = 8",
    );
    assert!(SceneConfig::parse(&ok, Path::new("ok.toml")).is_ok());
}

/// An object's velocity moves it in a straight line from where the file puts it: the
/// world's pixel map at t has the plane's truth v t farther; an impossible velocity is
/// refused with its line and range.
#[test]
fn a_moving_object_is_where_its_velocity_takes_it() {
    let text = format!("{MINIMAL}velocity_m_per_s = [0.0, 0.0, 0.05]\n");
    let s = SceneConfig::parse(&text, Path::new("m.toml")).unwrap();
    assert!(
        s.moving()
            && !SceneConfig::parse(MINIMAL, Path::new("m.toml"))
                .unwrap()
                .moving()
    );
    let small = text.replace(
        "[camera]\n",
        "[camera]\nwidth = 8\nheight = 4\npixel_pitch_m = [8e-4, 6e-4]\n",
    );
    let w =
        crate::world::World::new(SceneConfig::parse(&small, Path::new("m.toml")).unwrap()).unwrap();
    let (now, later) = (w.pixels_at(0.0), w.pixels_at(2.0));
    assert_eq!(now, w.pixels);
    for i in 0..now.hit.len() {
        assert!(now.hit[i] && later.hit[i]);
        let dz = later.truth_depth_m[i] - now.truth_depth_m[i];
        assert!((dz - 0.1).abs() < 1e-9, "pixel {i}: {dz}");
    }
    for (v, allowed) in [
        ("[0.0, 0.0, 200.0]", "at most 100 m/s"),
        ("[0.0, nan, 0.0]", "finite"),
    ] {
        let bad = format!("{MINIMAL}velocity_m_per_s = {v}\n");
        let e = SceneConfig::parse(&bad, Path::new("v.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("v.toml") && e.contains("velocity_m_per_s") && e.contains(allowed),
            "{e}"
        );
        assert!(e.starts_with("v.toml:16:"), "{e}");
    }
}

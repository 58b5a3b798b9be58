//! `pptof view` in a real browser: Debian's Chromium, headless, driven through
//! chromedriver's WebDriver protocol (plain HTTP/1.1 and JSON, spoken here over a
//! `TcpStream`), against a daemon on the small simulated bench. scripts/setup-debian-tests
//! installs both (packages chromium and chromium-driver); without them this test fails
//! and says so.
//!
//! With `PPTOF_VIEWER_SCREENSHOT=FILE` the test also saves the page as a PNG (how
//! docs/images/viewer.png was made).

use crate::bench;

use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::webdriver;
use webdriver::{Browser, Kill};

/// The viewer's page state ([`PAGE_STATE`]) once a condition holds.
trait Page {
    fn wait(&self, what: &str, within: Duration, pred: impl Fn(&Value) -> bool) -> Value;
}

impl Page for Browser {
    fn wait(&self, what: &str, within: Duration, pred: impl Fn(&Value) -> bool) -> Value {
        self.wait_for(PAGE_STATE, what, within, pred)
    }
}

/// What the page shows: its figures, the colour bar's labels, the badge and banner, and
/// how many distinct colours the image canvas holds (1 when blank).
const PAGE_STATE: &str = r#"
const t = (id) => document.getElementById(id).textContent;
// Drawn on the page, as the user sees it (not merely marked hidden).
const shown = (id) => getComputedStyle(document.getElementById(id)).display !== "none";
const c = document.getElementById("image");
const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
const colours = new Set();
for (let i = 0; i < d.length; i += 4) colours.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
return {frames: Number(t("frame-counter")), min: t("colorbar-min"), max: t("colorbar-max"),
        unit: t("colorbar-unit"), badge: t("daemon-state"), state: t("run-state"),
        banner: document.getElementById("banner").hidden ? "" : t("banner"),
        colours: colours.size, sweep: t("sweep-name"), delays: t("delays"),
        valid: t("valid"), legend: shown("legend"), bar: shown("colorbar"),
        output: document.getElementById("output").value};
"#;

/// Switch the page's view to `output`.
fn show(browser: &Browser, output: &str) {
    browser.run(&format!(
        r#"const s = document.getElementById("output"); s.value = "{output}"; s.onchange(); return 0;"#
    ));
}

/// The cursor over the first valid pixel at or after index `from`: the pixel's index and
/// the readout the page shows for it.
const READOUT: &str = r#"
const c = document.getElementById("image");
const from = arguments[0];
const w = c.width, h = c.height;
// The validity the page drew from is in the image's colours: ask the page's own arrays.
const v = frame.validity;
let i = from;
while (i < v.length && v[i] !== 0) i++;
const r = c.getBoundingClientRect();
const x = r.left + ((i % w) + 0.5) * r.width / w, y = r.top + (Math.floor(i / w) + 0.5) * r.height / h;
c.dispatchEvent(new MouseEvent("mousemove", {clientX: x, clientY: y, bubbles: true}));
return {i: i, text: document.getElementById("readout").textContent};
"#;

/// `pptof view` of the daemon at `socket` on a free loopback port, under a limit of
/// `descriptors` open files if given; the process and the page's address it printed.
fn view(socket: &std::path::Path, descriptors: Option<u32>) -> (Kill, String) {
    let limit = descriptors.map_or(String::new(), |n| format!("ulimit -n {n} && "));
    let mut view = Kill(
        Command::new("sh")
            .arg("-c")
            .arg(format!(
                "{limit}exec \"$0\" view --listen 127.0.0.1:0 --socket \"$1\""
            ))
            .arg(env!("CARGO_BIN_EXE_pptof"))
            .arg(socket)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut url = String::new();
    BufReader::new(view.0.stdout.take().unwrap())
        .read_line(&mut url)
        .unwrap();
    let url = url.trim().to_string();
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");
    (view, url)
}

#[test]
fn the_viewer_shows_live_depth_in_a_real_browser_and_a_stopped_daemon_as_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = bench::spawn(dir.path(), "");
    let world = bench::truth(dir.path());
    let (_view, url) = view(&daemon.socket, None);

    let browser = Browser::start();
    browser.go(&url);
    let first = browser.wait("a frame drawn", Duration::from_secs(30), |v| {
        v["frames"].as_u64() > Some(0) && v["colours"].as_u64() > Some(50)
    });
    assert_eq!(first["badge"], "connected, running", "{first}");
    assert_eq!(first["unit"], "mm");
    assert_eq!(first["sweep"], "small-16");
    assert_eq!(first["delays"].as_str().unwrap().split(", ").count(), 16);
    // The frame counter advances.
    let n = first["frames"].as_u64().unwrap();
    browser.wait("the counter advancing", Duration::from_secs(20), |v| {
        v["frames"].as_u64() > Some(n + 2)
    });
    // The colour bar spans the scene's depths: its ends lie within the ground truth's
    // range of z-depths (plus the noise of a frame), and it is not a sliver.
    let truth: Vec<f64> = (0..world.pixels.hit.len())
        .filter(|&i| world.pixels.hit[i] && world.pixels.signal_e[i] > 0.0)
        .map(|i| world.pixels.truth_depth_m[i] * 1e3)
        .collect();
    let (tmin, tmax) = truth
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &z| {
            (a.min(z), b.max(z))
        });
    let now = browser.run(PAGE_STATE);
    let lo: f64 = now["min"].as_str().unwrap().parse().unwrap();
    let hi: f64 = now["max"].as_str().unwrap().parse().unwrap();
    assert!(
        lo > tmin - 30.0 && hi < tmax + 30.0 && lo < hi,
        "colour bar {lo}..{hi} mm, the scene {tmin:.1}..{tmax:.1} mm"
    );
    // The depth view has its colour bar and no legend.
    assert_eq!(
        (now["bar"].as_bool(), now["legend"].as_bool()),
        (Some(true), Some(false)),
        "{now}"
    );
    // The cursor's readout: the pixel's depth (against the ground truth), amplitude,
    // CRLB and validity name.
    let centre = world.pixels.hit.len() / 2;
    let r = browser.run_with(READOUT, &[json!(centre)]);
    let i = r["i"].as_u64().unwrap() as usize;
    let text = r["text"].as_str().unwrap();
    let (col, row) = (i % 80, i / 80);
    assert!(
        text.starts_with(&format!("({col}, {row}): depth ")) && text.ends_with(", valid"),
        "{text}"
    );
    let depth_mm: f64 = text
        .split("depth ")
        .nth(1)
        .and_then(|t| t.split(" mm").next())
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        (depth_mm - world.pixels.truth_depth_m[i] * 1e3).abs() < 50.0,
        "{text} vs the truth {:.1} mm",
        world.pixels.truth_depth_m[i] * 1e3
    );
    assert!(
        text.contains(" DN, CRLB ") && text.contains(" mm, valid"),
        "{text}"
    );
    // Each view shows what it should: validity its legend (every swatch coloured and
    // outlined) and no colour bar; the others a colour bar and no legend.
    for (output, legend) in [
        ("validity", true),
        ("crlb", false),
        ("amplitude", false),
        ("depth", false),
    ] {
        show(&browser, output);
        let v = browser.wait(output, Duration::from_secs(10), |v| {
            v["output"] == output && v["legend"].as_bool() == Some(legend)
        });
        assert_eq!(v["bar"].as_bool(), Some(!legend), "{output}: {v}");
        assert_eq!(v["min"] == "", legend, "{output}: {v}");
        if legend {
            let swatches = browser.run(
                r##"return Array.from(document.querySelectorAll("#legend i")).map((e) => {
                     const s = getComputedStyle(e);
                     return [s.backgroundColor, s.borderTopWidth, e.parentElement.textContent];
                   });"##,
            );
            let swatches = swatches.as_array().unwrap();
            assert_eq!(swatches.len(), 11, "{swatches:?}");
            for sw in swatches {
                let (bg, border) = (sw[0].as_str().unwrap(), sw[1].as_str().unwrap());
                assert!(
                    bg != "rgb(255, 255, 255)" && bg != "rgba(0, 0, 0, 0)" && border != "0px",
                    "a swatch that does not show: {sw}"
                );
            }
        }
    }
    // A fixed range replaces the percentiles.
    browser.run(
        r#"document.getElementById("range-min").value = "200";
           document.getElementById("range-max").value = "300";
           const f = document.getElementById("fixed-range"); f.checked = true; f.onchange(); return 0;"#,
    );
    let fixed = browser.wait("the fixed range", Duration::from_secs(10), |v| {
        v["min"] == "200.0" && v["max"] == "300.0"
    });
    assert_eq!(fixed["unit"], "mm");
    // The 3-D view: axes and a zoom that the wheel changes.
    let zoom = |b: &Browser| b.run(r#"return document.getElementById("points-zoom").textContent;"#);
    let before = zoom(&browser);
    assert!(before.as_str().unwrap().contains("zoom 1.00x"), "{before}");
    browser.run(
        r#"document.getElementById("points").dispatchEvent(new WheelEvent("wheel", {deltaY: -500, cancelable: true})); return 0;"#,
    );
    let after = zoom(&browser);
    assert!(after.as_str().unwrap().contains("zoom 1.65x"), "{after}");
    if let Ok(path) = std::env::var("PPTOF_VIEWER_SCREENSHOT") {
        std::fs::write(path, browser.screenshot_png()).unwrap();
    }
    let png = browser.screenshot_png();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // Stop and start from the page.
    browser.click("#stop");
    browser.wait("idle after Stop", Duration::from_secs(20), |v| {
        v["state"] == "idle"
    });
    browser.click("#start");
    let before = browser.wait("running after Start", Duration::from_secs(20), |v| {
        v["state"] == "running"
    });
    browser.wait("frames after Start", Duration::from_secs(20), |v| {
        v["frames"].as_u64() > before["frames"].as_u64()
    });
    // A stopped daemon is shown as such, not as a frozen last frame.
    daemon.shutdown().unwrap();
    let gone = browser.wait("the daemon shown gone", Duration::from_secs(10), |v| {
        v["badge"] == "daemon unreachable"
    });
    assert!(
        gone["banner"]
            .as_str()
            .unwrap()
            .contains("The daemon is not answering"),
        "{gone}"
    );
}

/// One raw HTTP/1.1 exchange with the viewer at `port`: `head` is the request without its
/// final blank line (a Connection: close is added); the status code and the body.
fn raw_http(port: u16, head: &str, body: &str) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "{head}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut reply = String::new();
    let _ = s.read_to_string(&mut reply);
    let code = reply
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {reply:?}"));
    let body = reply
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (code, body)
}

/// `pptof view` under attack, as a page in the lab PC's browser could mount it: a
/// cross-site form post and a request missing its Origin are 403, a request naming another
/// host (DNS rebinding) is 421 for reads and changes alike, and none of them changes the
/// daemon; the page's own request with this run's token works. 300 half-sent requests,
/// against a viewer limited to 256 descriptors, leave the page loading within 2 s, and a
/// half-sent request is closed after the 10 s header deadline.
#[test]
fn no_other_page_can_drive_the_viewer_and_slow_clients_cannot_lock_it() {
    use pptof_protocol::status::RunState;
    let dir = tempfile::tempdir().unwrap();
    let daemon = bench::spawn(dir.path(), "");
    let state = || daemon.shared.status().state;
    let (_view, url) = view(&daemon.socket, Some(256));
    let port: u16 = url
        .trim_start_matches("http://127.0.0.1:")
        .trim_end_matches('/')
        .parse()
        .unwrap();
    let t0 = Instant::now();
    while state() != RunState::Running {
        assert!(t0.elapsed() < Duration::from_secs(20), "the daemon runs");
        std::thread::sleep(Duration::from_millis(50));
    }
    let host = format!("Host: 127.0.0.1:{port}");
    let origin = format!("Origin: http://127.0.0.1:{port}");

    // Half-sent requests, opened first: the page must still load past them.
    let slow: Vec<TcpStream> = (0..300)
        .map(|_| {
            let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
            write!(s, "GET / HTTP/1.1\r\n{host}\r\nX-Slow: ").unwrap();
            s
        })
        .collect();
    let opened = Instant::now();
    let t = Instant::now();
    let (code, page) = raw_http(port, &format!("GET / HTTP/1.1\r\n{host}"), "");
    for asset in ["/viewer.js", "/viewer.css", "/api/state"] {
        let (c, _) = raw_http(port, &format!("GET {asset} HTTP/1.1\r\n{host}"), "");
        assert_eq!(c, 200, "{asset}");
    }
    let load = t.elapsed();
    eprintln!("the page and its three requests past 300 half-sent ones: {load:?}");
    assert_eq!(code, 200);
    assert!(
        load < Duration::from_secs(2),
        "the page loads in {load:?} past 300 half-sent requests"
    );

    // A cross-site form: the browser sends the foreign Origin and a form body.
    let form = "Content-Type: application/x-www-form-urlencoded";
    for path in ["/api/stop", "/api/start"] {
        let (code, body) = raw_http(
            port,
            &format!("POST {path} HTTP/1.1\r\n{host}\r\nOrigin: http://evil.example\r\n{form}"),
            "sweep=wide",
        );
        assert_eq!(code, 403, "{path}: {body}");
        assert!(body.contains("evil.example"), "{body}");
    }
    // No Origin at all, or the right Origin without this run's token.
    let (code, _) = raw_http(port, &format!("POST /api/stop HTTP/1.1\r\n{host}"), "");
    assert_eq!(code, 403);
    let (code, body) = raw_http(
        port,
        &format!("POST /api/stop HTTP/1.1\r\n{host}\r\n{origin}\r\nX-Pptof-Token: 0000"),
        "",
    );
    assert_eq!(code, 403, "{body}");
    // DNS rebinding: the attacker's name for this address, for reads and changes.
    let rebound = format!("Host: rebind.evil.example:{port}");
    for (method, path) in [
        ("GET", "/api/frame/depth"),
        ("GET", "/"),
        ("POST", "/api/start"),
    ] {
        let (code, _) = raw_http(
            port,
            &format!(
                "{method} {path} HTTP/1.1\r\n{rebound}\r\nOrigin: http://rebind.evil.example:{port}\r\nContent-Type: application/json"
            ),
            "{}",
        );
        assert_eq!(code, 421, "{method} {path}");
    }
    assert_eq!(
        state(),
        RunState::Running,
        "nothing above changed the daemon"
    );
    assert_eq!(daemon.shared.status().sweep.as_deref(), Some("small-16"));

    // The page's own request, with the token it was served.
    let token = page
        .split("name=\"pptof-token\" content=\"")
        .nth(1)
        .and_then(|r| r.split('"').next())
        .unwrap()
        .to_string();
    assert_eq!(token.len(), 32, "{token}");
    let with_token = format!("{host}\r\n{origin}\r\nX-Pptof-Token: {token}");
    let (code, body) = raw_http(
        port,
        &format!("POST /api/stop HTTP/1.1\r\n{with_token}"),
        "",
    );
    assert_eq!(code, 200, "{body}");
    let t0 = Instant::now();
    while state() != RunState::Idle {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "stopped by the page"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, body) = raw_http(
        port,
        &format!("POST /api/start HTTP/1.1\r\n{with_token}\r\nContent-Type: application/json"),
        r#"{"sweep": "small-8"}"#,
    );
    assert_eq!(code, 200, "{body}");

    // The newest half-sent request (never pushed out by a newer one) is closed at the
    // header deadline, 10 s after it began.
    let mut last = slow.into_iter().last().unwrap();
    last.set_read_timeout(Some(Duration::from_secs(15)))
        .unwrap();
    let mut buf = [0u8; 512];
    let n = last.read(&mut buf).unwrap_or(0);
    let closed_after = opened.elapsed();
    eprintln!("a half-sent request closed after {closed_after:?}");
    assert!(
        closed_after > Duration::from_secs(9) && closed_after < Duration::from_secs(13),
        "closed after {closed_after:?} ({} bytes: {:?})",
        n,
        String::from_utf8_lossy(&buf[..n])
    );
}

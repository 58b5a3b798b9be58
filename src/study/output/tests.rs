//! The plots: every series shown, legends out of the data, ticks, colour bars.
use super::*;

fn pixels(path: &Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

/// Every series shows: its colour among the data's pixels above the legend panel and
/// again in the panel; nothing of the legend is drawn over the data.
#[test]
fn every_series_shows_and_the_legend_stays_out_of_the_data() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.png");
    let series: Vec<Series> = (0..12)
        .map(|k| Series {
            label: format!("series {k}"),
            points: (0..20).map(|i| (i as f64, (k * 20 + i) as f64)).collect(),
            bound: k == 11,
        })
        .collect();
    line_plot(&path, "t", ("x", "y"), &series, Scale::Linear).unwrap();
    let img = pixels(&path);
    let split = PLOT_SIZE.1 - legend_height(series.len());
    let has = |c: RGBColor, rows: std::ops::Range<u32>| {
        rows.into_iter()
            .any(|y| (0..PLOT_SIZE.0).any(|x| img.get_pixel(x, y).0 == [c.0, c.1, c.2]))
    };
    for k in 0..series.len() {
        assert!(has(colour(k), 0..split), "series {k} not drawn");
        assert!(
            has(colour(k), split..PLOT_SIZE.1),
            "series {k} not in the legend"
        );
    }
}

#[test]
fn integer_ticks_have_no_decimal_point() {
    assert_eq!(tick(&50.0), "50");
    assert_eq!(tick(&-3.0), "-3");
    assert_eq!(tick(&0.25), "0.25");
    assert_eq!(tick(&0.0), "0");
    assert_eq!(tick(&2.5e-5), "2.5e-5");
    assert_eq!(tick(&1e-4), "1e-4");
}

#[test]
fn a_map_has_a_colour_bar() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.png");
    let values: Vec<f64> = (0..400).map(|i| i as f64 * 1e-3).collect();
    image_plot(&path, "map", "m", 20, 20, &values).unwrap();
    let img = pixels(&path);
    let x = PLOT_SIZE.0 - COLOUR_BAR_W + 20;
    let colours: std::collections::HashSet<[u8; 3]> =
        (0..PLOT_SIZE.1).map(|y| img.get_pixel(x, y).0).collect();
    assert!(colours.len() > 100, "{} colours in the bar", colours.len());
}

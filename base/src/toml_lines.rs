//! Where a key sits in a TOML file's text, so an error can name its line: the scene
//! files, the daemon's config and the sweep files all report a wrong key this way.

/// Where a key sits in the source text, for error messages: `table` is the table name,
/// `index` the occurrence for arrays of tables, `key` the key (empty for the header).
pub fn locate(text: &str, table: &str, index: usize, key: &str) -> usize {
    let mut current: Option<(String, usize)> = None;
    let mut counts = std::collections::HashMap::<String, usize>::new();
    let mut header_line = 1;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(name) = line.strip_prefix("[[").and_then(|l| l.split("]]").next()) {
            let name = name.trim().to_string();
            let c = counts.entry(name.clone()).or_insert(0);
            current = Some((name, *c));
            *c += 1;
        } else if let Some(name) = line.strip_prefix('[').and_then(|l| l.split(']').next()) {
            current = Some((name.trim().to_string(), 0));
        } else if let Some((t, idx)) = &current {
            if t == table && *idx == index && !key.is_empty() {
                let k = line
                    .split('=')
                    .next()
                    .unwrap_or("")
                    .trim()
                    .trim_matches('"');
                if k == key && line.contains('=') {
                    return i + 1;
                }
            }
            continue;
        } else {
            continue;
        }
        if let Some((t, idx)) = &current {
            if t == table && *idx == index {
                header_line = i + 1;
            }
        }
    }
    header_line
}

#[cfg(test)]
mod tests {
    use super::locate;

    /// A key is found in its own table and occurrence, a missing key falls back to its
    /// table's header, and a table that is not there to line 1.
    #[test]
    fn keys_are_found_in_their_table_and_occurrence() {
        let text = "top = 1\n\
                    [camera]\n\
                    width = 640\n\
                    \"height\" = 240\n\
                    [[surface]]\n\
                    kind = \"plane\"\n\
                    [[surface]]\n\
                    kind = \"sphere\"\n\
                    radius = 0.1\n";
        assert_eq!(locate(text, "camera", 0, "width"), 3);
        assert_eq!(locate(text, "camera", 0, "height"), 4);
        assert_eq!(locate(text, "camera", 0, "depth"), 2);
        assert_eq!(locate(text, "surface", 0, "kind"), 6);
        assert_eq!(locate(text, "surface", 1, "kind"), 8);
        assert_eq!(locate(text, "surface", 1, "radius"), 9);
        assert_eq!(locate(text, "surface", 1, ""), 7);
        assert_eq!(locate(text, "lens", 0, "k1"), 1);
    }
}

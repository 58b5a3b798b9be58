//! Unix groups from /etc/group: the socket is handed to `[daemon] socket_group`, and
//! `pptof doctor` checks that group and its members.

/// The numeric id of a group, from /etc/group.
pub fn group_id(name: &str) -> Option<u32> {
    groups()
        .into_iter()
        .find(|(n, _, _)| n == name)
        .map(|g| g.1)
}

/// /etc/group as (name, gid, members).
pub fn groups() -> Vec<(String, u32, Vec<String>)> {
    std::fs::read_to_string("/etc/group")
        .unwrap_or_default()
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split(':').collect();
            (f.len() >= 4).then(|| {
                (
                    f[0].to_string(),
                    f[2].parse().unwrap_or(u32::MAX),
                    f[3].split(',')
                        .filter(|s| !s.is_empty())
                        .map(String::from)
                        .collect(),
                )
            })
        })
        .collect()
}

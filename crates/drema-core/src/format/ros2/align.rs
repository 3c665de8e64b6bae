//! Timestamp alignment: the sample of a time-sorted stream nearest to a time, or within a tolerance.

/// The sample of a time-sorted list nearest to `time`.
pub(super) fn nearest<T>(list: &[(u64, T)], time: u64) -> Option<(u64, &T)> {
    let i = list.partition_point(|(t, _)| *t < time);
    let a = i.checked_sub(1).map(|j| (list[j].0, &list[j].1));
    let b = list.get(i).map(|(t, v)| (*t, v));
    match (a, b) {
        (Some(a), Some(b)) => Some(if time - a.0 <= b.0 - time { a } else { b }),
        (a, b) => a.or(b),
    }
}

/// The sample of a time-sorted list nearest to `time`, if it is within `tolerance` ns.
pub(super) fn within<T>(list: &[(u64, T)], time: u64, tolerance: u64) -> Option<&T> {
    nearest(list, time)
        .filter(|(t, _)| t.abs_diff(time) <= tolerance)
        .map(|(_, v)| v)
}

//! Wall-clock time of named sub-stages, for the stages' reports and `-v`.
//!
//! A stage's hot loops are deep in the library (a dense round sits four
//! calls below `match`), and threading a profiler argument through every
//! one of them would touch every signature for a report field. Instead a
//! `span` guard adds its elapsed time to a per-thread table under its name,
//! and the stage that owns the report takes the table (`take`) when it is
//! done. GPU work in these paths waits on its readback, so wall time is the
//! time the sub-stage cost, kernels included.
//!
//! Names are dotted paths (`dense.sweep`); a span may sit inside another,
//! so the rows of one table overlap and need not add up.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::time::Instant;

/// One row of a table: how many spans of a name ran and their total, or
/// for a counter (`count`) how many things it counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stat {
    pub calls: u64,
    pub seconds: f64,
    #[serde(skip_serializing_if = "is_zero")]
    pub items: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// Sub-stage name to its total, in name order.
pub type Table = BTreeMap<String, Stat>;

thread_local! {
    static TABLE: RefCell<Table> = const { RefCell::new(BTreeMap::new()) };
}

/// Times from creation to drop, then adds to `name`'s row.
#[must_use = "a span times until it is dropped"]
pub struct Span {
    name: &'static str,
    start: Instant,
}

impl Drop for Span {
    fn drop(&mut self) {
        add(self.name, self.start.elapsed().as_secs_f64());
    }
}

/// Start timing `name` on this thread.
pub fn span(name: &'static str) -> Span {
    Span { name, start: Instant::now() }
}

/// Time `f` under `name`.
pub fn time<T>(name: &'static str, f: impl FnOnce() -> T) -> T {
    let _s = span(name);
    f()
}

/// One more call of `name`, adding `seconds` and `items` to its row.
fn record(name: &str, seconds: f64, items: u64) {
    TABLE.with(|t| {
        let mut t = t.borrow_mut();
        let row = t.entry(name.to_string()).or_default();
        row.calls += 1;
        row.seconds += seconds;
        row.items += items;
    });
}

/// Add `seconds` (one call) to `name`'s row.
pub fn add(name: &str, seconds: f64) {
    record(name, seconds, 0);
}

/// Count `items` things (queries swept, candidates stopped) under `name`.
pub fn count(name: &str, items: u64) {
    record(name, 0.0, items);
}

/// What `name` has counted on this thread so far.
pub fn counted(name: &str) -> u64 {
    TABLE.with(|t| t.borrow().get(name).map_or(0, |r| r.items))
}

/// This thread's table, emptied.
pub fn take() -> Table {
    TABLE.with(|t| std::mem::take(&mut *t.borrow_mut()))
}

/// One line per row, for the log: `name  calls  seconds`.
pub fn lines(table: &Table) -> Vec<String> {
    let width = table.keys().map(|k| k.len()).max().unwrap_or(0);
    table
        .iter()
        .map(|(k, s)| match s.items {
            0 => format!("{k:<width$}  {:>7} calls  {:>9.3} s", s.calls, s.seconds),
            n => format!("{k:<width$}  {:>7} calls  {n:>9} counted", s.calls),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_add_up_per_name_and_take_empties_the_table() {
        take();
        for _ in 0..3 {
            let _s = span("a.b");
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        add("c", 1.5);
        let v = time("d", || 7);
        count("e", 5);
        count("e", 2);
        assert_eq!(v, 7);
        let t = take();
        assert_eq!(t["a.b"].calls, 3);
        assert!(t["a.b"].seconds >= 0.006, "{:?}", t["a.b"]);
        assert_eq!(t["c"], Stat { calls: 1, seconds: 1.5, items: 0 });
        assert_eq!(t["d"].calls, 1);
        assert_eq!(t["e"], Stat { calls: 2, seconds: 0.0, items: 7 });
        assert!(take().is_empty());
        let l = lines(&t);
        assert_eq!(l.len(), 4);
        assert!(l[3].starts_with("e ") && l[3].ends_with("7 counted"), "{}", l[3]);
    }

    #[test]
    fn tables_are_per_thread() {
        take();
        add("here", 1.0);
        let other = std::thread::spawn(|| {
            add("there", 1.0);
            take()
        })
        .join()
        .unwrap();
        assert_eq!(other.keys().collect::<Vec<_>>(), ["there"]);
        assert_eq!(take().keys().collect::<Vec<_>>(), ["here"]);
    }
}

//! Catching a dependency's panic without its message and backtrace on stderr: parry's VHACD
//! can panic inside its convex hull on degenerate voxel parts; the build catches that, retries
//! and says so in its own warning, so the default hook's backtrace would only look like a
//! crash in the user's terminal.

use std::cell::Cell;
use std::sync::Once;

thread_local! {
    static QUIET: Cell<bool> = const { Cell::new(false) };
}
static HOOK: Once = Once::new();

/// Runs `f` and returns its value, or None when it panicked. While `f` runs, a panic on this
/// thread prints nothing; panics elsewhere (other threads, or this one outside `f`) go to the
/// hook that was installed before, as always. The caller reports the failure its own way.
pub(crate) fn catch_quietly<R>(f: impl FnOnce() -> R) -> Option<R> {
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(Cell::get) {
                previous(info);
            }
        }));
    });
    let was = QUIET.with(|q| q.replace(true));
    let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).ok();
    QUIET.with(|q| q.set(was));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_inside_is_caught_and_the_thread_is_loud_again_after() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        // The hook before ours counts what reaches it (this is the only test here that
        // panics, so the counter sees only this thread's panics).
        static PRINTED: AtomicUsize = AtomicUsize::new(0);
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            PRINTED.fetch_add(1, Ordering::SeqCst);
            default(info);
        }));
        assert_eq!(catch_quietly(|| 3), Some(3));
        let caught: Option<()> = catch_quietly(|| panic!("degenerate hull"));
        assert_eq!(caught, None);
        assert!(!QUIET.with(Cell::get));
        // Nested: the inner catch leaves the outer one quiet.
        let outer = catch_quietly(|| {
            assert_eq!(catch_quietly(|| -> u8 { panic!("inner") }), None);
            QUIET.with(Cell::get)
        });
        assert_eq!(outer, Some(true));
        assert_eq!(
            PRINTED.load(Ordering::SeqCst),
            0,
            "a caught panic was printed"
        );
        // Outside, panics reach the previous hook as before.
        assert!(std::panic::catch_unwind(|| panic!("loud")).is_err());
        assert_eq!(PRINTED.load(Ordering::SeqCst), 1);
    }
}

//! Where a step's parallel loops run: on rayon's pool (the default), or all on the calling
//! thread inside [`serial`].
//!
//! Every loop of a step gives the same bits either way (each task's arithmetic is its own), so
//! this only decides the cost. One step on a one-thread pool pays two thread hand-overs (the
//! caller wakes the pool's thread, which wakes the caller when done): 0.1-0.3 ms on a busy
//! 2-core machine, as much as the step's own work at N = 3,000. [`serial`] runs it inline.

use std::cell::Cell;

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with this crate's parallel loops running serially on the calling thread (rayon is
/// not entered). Nested calls are fine; the previous mode is restored when `f` returns or
/// unwinds.
pub fn serial<T>(f: impl FnOnce() -> T) -> T {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.with(|s| s.set(self.0));
        }
    }
    let _restore = Restore(SERIAL.with(|s| s.replace(true)));
    f()
}

/// Whether the calling thread is inside [`serial`].
pub fn is_serial() -> bool {
    SERIAL.with(Cell::get)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serial_nests_and_restores() {
        assert!(!is_serial());
        serial(|| {
            assert!(is_serial());
            serial(|| assert!(is_serial()));
            assert!(is_serial());
        });
        assert!(!is_serial());
        let r = std::panic::catch_unwind(|| serial(|| panic!("inside")));
        assert!(r.is_err());
        assert!(!is_serial());
    }
}

//! The process's heap: freed memory stays with the process.
//!
//! A step allocates and frees vectors of the particle count (the PPE's right-hand sides and
//! Krylov vectors, 180 kB each at 22 300 particles) and of the pair count (operator weights,
//! the matrix: megabytes). With glibc's defaults, blocks above the mmap threshold are
//! mapped and unmapped each time, and the top of the heap is returned to the system once
//! 128 kB of it are free; every new vector then faults its pages in again. Measured on the
//! benchmark tank (`examples/stage_timing.rs`, d = 10 mm, 60 steps of 6 iterations, 5 pairs
//! back to back): system time 1.25 s → 0.53 s and wall time ×0.82 with the thresholds
//! below. The process keeps its peak heap until it exits, which it reaches anyway.

/// Blocks up to this size come from the heap (glibc's largest mmap threshold on 64-bit).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: libc::c_int = 32 << 20;
/// Free memory at the top of the heap is returned to the system only beyond this.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const TRIM_THRESHOLD: libc::c_int = 1 << 30;

/// Sets glibc's mmap and trim thresholds so that freed blocks are reused, not unmapped (no
/// effect elsewhere). Call once at start-up, before the threads start.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it is called before any thread of
    // this process allocates concurrently.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
    }
}

/// `n` default values (zeros), written by the rayon threads. A reused heap block is not
/// known to be zero, so `vec![0.0; n]` then clears it in one serial memset; for the
/// operator weights (tens of MB a step at 22 300 particles) perf put 1.1 % of the
/// benchmark step's samples in that memset. (The whole-process gain was within the
/// machine's noise: 0.98, 0.89–1.32, over 10 pairs of `examples/stage_timing.rs`.)
pub fn zeroed<T: Copy + Default + Send + Sync>(n: usize) -> Vec<T> {
    use rayon::prelude::*;
    let mut v = Vec::with_capacity(n);
    v.par_extend(rayon::iter::repeat_n(T::default(), n));
    v
}

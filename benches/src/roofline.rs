//! Peak floating-point throughput and memory bandwidth of this machine, measured now.

use std::time::Instant;

use rayon::prelude::*;

/// Peak double-precision FMA throughput in GFlop/s (2 flops per FMA) on `threads` threads.
///
/// Uses AVX-512 or AVX2+FMA when the CPU has them (runtime detection), with enough independent
/// accumulators to hide the FMA latency; falls back to scalar `mul_add`.
pub fn peak_fma_gflops(threads: usize) -> f64 {
    peak_of(threads, fma_kernel)
}

/// Peak single-precision FMA throughput in GFlop/s (2 flops per FMA, twice the lanes of
/// [`peak_fma_gflops`] per register) on `threads` threads, measured the same way.
pub fn peak_fma_gflops_f32(threads: usize) -> f64 {
    peak_of(threads, fma_kernel_f32)
}

/// The best rate of `kernel` (returns its flops) over five timed runs on `threads` threads.
fn peak_of(threads: usize, kernel: fn(u64, f64) -> u64) -> f64 {
    let iters: u64 = 20_000_000;
    // One OS thread per kernel, released together by a barrier; each records its own start
    // and end, and the rate is the flops over the span from the first start to the last end.
    // (With a thread pool a worker that wakes late lets another run both kernels one after
    // the other, which read as half the peak here: 109 instead of 212 GFlop/s; timing from
    // the spawning thread, which shares the two cores with the kernels, reads too high.)
    // Warm up, then the best of five.
    let mut best = 0.0f64;
    for rep in 0..6 {
        let barrier = std::sync::Barrier::new(threads);
        let runs: Vec<(u64, Instant, Instant)> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads)
                .map(|t| {
                    let barrier = &barrier;
                    s.spawn(move || {
                        barrier.wait();
                        let start = Instant::now();
                        let flops = kernel(iters, t as f64 * 1e-9);
                        (flops, start, Instant::now())
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().expect("FMA kernel")).collect()
        });
        let flops: u64 = runs.iter().map(|r| r.0).sum();
        let first = runs.iter().map(|r| r.1).min().expect("one thread");
        let last = runs.iter().map(|r| r.2).max().expect("one thread");
        if rep > 0 {
            best = best.max(flops as f64 / (last - first).as_secs_f64() / 1e9);
        }
    }
    best
}

/// Throughput of a large double-precision GEMM (faer, `n × n` times `n × n`, `threads`
/// threads) in GFlop/s, best of three after a warm-up: the rate a tuned library reaches on this
/// machine, the second reference of the roofline beside the tight FMA kernel.
pub fn gemm_gflops(threads: usize, n: usize) -> f64 {
    use faer::linalg::matmul::matmul;
    let a = faer::Mat::<f64>::from_fn(n, n, |i, j| ((i * 31 + j * 17) % 97) as f64 / 97.0);
    let b = faer::Mat::<f64>::from_fn(n, n, |i, j| ((i * 13 + j * 7) % 89) as f64 / 89.0);
    let mut c = faer::Mat::<f64>::zeros(n, n);
    let par = if threads > 1 { faer::Par::rayon(threads) } else { faer::Par::Seq };
    let mut best = 0.0f64;
    for rep in 0..4 {
        let start = Instant::now();
        matmul(c.as_mut(), faer::Accum::Replace, a.as_ref(), b.as_ref(), 1.0, par);
        let secs = start.elapsed().as_secs_f64();
        if rep > 0 {
            best = best.max(2.0 * (n as f64).powi(3) / secs / 1e9);
        }
    }
    std::hint::black_box(&c);
    best
}

/// Runs the kernel; returns the number of flops performed.
fn fma_kernel(iters: u64, seed: f64) -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked just above).
            return unsafe { x86::fma512(iters, seed) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { x86::fma256(iters, seed) };
        }
    }
    let mut acc = [seed; 8];
    let (a, b) = (0.999_999_9, 1e-9);
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = x.mul_add(a, b);
        }
    }
    std::hint::black_box(acc);
    iters * 8 * 2
}

/// [`fma_kernel`] in f32; returns the number of flops performed.
fn fma_kernel_f32(iters: u64, seed: f64) -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked just above).
            return unsafe { x86::fma512_ps(iters, seed as f32) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { x86::fma256_ps(iters, seed as f32) };
        }
    }
    let mut acc = [seed as f32; 8];
    let (a, b) = (0.999_999_9f32, 1e-9f32);
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = x.mul_add(a, b);
        }
    }
    std::hint::black_box(acc);
    iters * 8 * 2
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn fma256(iters: u64, seed: f64) -> u64 {
        let a = _mm256_set1_pd(0.999_999_9);
        let b = _mm256_set1_pd(1e-9);
        let mut acc = [_mm256_set1_pd(seed); 12];
        for _ in 0..iters {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_pd(*x, a, b);
            }
        }
        std::hint::black_box(acc);
        iters * 12 * 4 * 2
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn fma512(iters: u64, seed: f64) -> u64 {
        let a = _mm512_set1_pd(0.999_999_9);
        let b = _mm512_set1_pd(1e-9);
        let mut acc = [_mm512_set1_pd(seed); 12];
        for _ in 0..iters {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_pd(*x, a, b);
            }
        }
        std::hint::black_box(acc);
        iters * 12 * 8 * 2
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn fma256_ps(iters: u64, seed: f32) -> u64 {
        let a = _mm256_set1_ps(0.999_999_9);
        let b = _mm256_set1_ps(1e-9);
        let mut acc = [_mm256_set1_ps(seed); 12];
        for _ in 0..iters {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        std::hint::black_box(acc);
        iters * 12 * 8 * 2
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn fma512_ps(iters: u64, seed: f32) -> u64 {
        let a = _mm512_set1_ps(0.999_999_9);
        let b = _mm512_set1_ps(1e-9);
        let mut acc = [_mm512_set1_ps(seed); 12];
        for _ in 0..iters {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        std::hint::black_box(acc);
        iters * 12 * 16 * 2
    }
}

/// STREAM triad `a[i] = b[i] + s·c[i]` bandwidth in GB/s on `threads` threads, counting
/// 24 bytes per element (two reads, one write), over `mib` MiB per array.
pub fn stream_triad_gbs(threads: usize, mib: usize) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    let n = mib * 1024 * 1024 / 8;
    let b: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let c: Vec<f64> = (0..n).map(|i| (n - i) as f64).collect();
    let mut a = vec![0.0f64; n];
    let chunk = n.div_ceil(threads * 8).max(1);
    let mut best = 0.0f64;
    for rep in 0..4 {
        let start = Instant::now();
        pool.install(|| {
            a.par_chunks_mut(chunk).enumerate().for_each(|(k, out)| {
                let off = k * chunk;
                let (bb, cc) = (&b[off..off + out.len()], &c[off..off + out.len()]);
                for i in 0..out.len() {
                    out[i] = bb[i] + 3.0 * cc[i];
                }
            })
        });
        let secs = start.elapsed().as_secs_f64();
        if rep > 0 {
            best = best.max(24.0 * n as f64 / secs / 1e9);
        }
    }
    std::hint::black_box(&a);
    best
}

/// Single-threaded copy bandwidth in GB/s (read + write counted: 16 bytes per element).
pub fn copy_gbs(mib: usize) -> f64 {
    let n = mib * 1024 * 1024 / 8;
    let src: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let mut dst = vec![0.0f64; n];
    let mut best = 0.0f64;
    for rep in 0..4 {
        let start = Instant::now();
        dst.copy_from_slice(&src);
        let secs = start.elapsed().as_secs_f64();
        if rep > 0 {
            best = best.max(16.0 * n as f64 / secs / 1e9);
        }
    }
    std::hint::black_box(&dst);
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_count_their_work() {
        assert_eq!(fma_kernel(10, 0.0) % 10, 0);
        assert!(stream_triad_gbs(1, 1) > 0.0);
    }
}

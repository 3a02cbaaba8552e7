use super::active::{nonzero_mask, Inputs};
use super::*;
use rand::{Rng, SeedableRng};

/// The MLP with each output's dot product computed by `dot(weight row, input row, bias)`.
fn reference_with(
    linears: &[(HostTensor, HostTensor)],
    input: &[f32],
    batch: usize,
    dot: impl Fn(&[f32], &[f32], f32) -> f32,
) -> Vec<f32> {
    let mut x = input.to_vec();
    for (k, (w, b)) in linears.iter().enumerate() {
        let (outs, ins) = (w.shape[0], w.shape[1]);
        let mut y = vec![0.0f32; batch * outs];
        for r in 0..batch {
            for o in 0..outs {
                let v = dot(&w.data[o * ins..(o + 1) * ins], &x[r * ins..(r + 1) * ins], b.data[o]);
                y[r * outs + o] = if k + 1 < linears.len() { v.max(0.0) } else { v };
            }
        }
        x = y;
    }
    x
}

/// The textbook definition, for comparison: dot products over PyTorch's `[out, in]` rows, in f64.
fn reference(linears: &[(HostTensor, HostTensor)], input: &[f32], batch: usize) -> Vec<f32> {
    reference_with(linears, input, batch, |w, x, bias| {
        (w.iter().zip(x).map(|(&w, &x)| w as f64 * x as f64).sum::<f64>() + bias as f64) as f32
    })
}

fn random_mlp(dims: &[usize], seed: u64) -> Vec<(HostTensor, HostTensor)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    dims.windows(2)
        .map(|d| {
            let scale = (2.0 / d[0] as f32).sqrt();
            let w = (0..d[0] * d[1]).map(|_| rng.gen_range(-1.0..1.0) * scale).collect();
            let b = (0..d[1]).map(|_| rng.gen_range(-0.1..0.1)).collect();
            (HostTensor::new(vec![d[1], d[0]], w), HostTensor::new(vec![d[1]], b))
        })
        .collect()
}

fn random_input(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| rng.gen_range(-2.0..2.0)).collect()
}

fn assert_close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= 1e-5 * scale, "{what}: value {i}: {g} vs {w} (scale {scale})");
    }
}

/// Half the values exactly zero, and input 1 zero in every row, as after a ReLU.
fn sparse_input(len: usize, width: usize, seed: u64) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..len)
        .map(|i| if i % width == 1 || rng.gen_bool(0.5) { 0.0 } else { rng.gen_range(-2.0..2.0) })
        .collect()
}

/// The decoder of cvae_02_3, latent 64, and an odd shape that exercises partial panels and tiles.
const SHAPES: [&[usize]; 2] = [&[94, 128, 256, 512, 1024, 114], &[7, 65, 1, 130, 3]];

fn supported_isas() -> Vec<Isa> {
    Isa::supported()
}

/// Rows alternately dense and half zero: a layer where some rows list their inputs and some not.
fn mixed_input(len: usize, width: usize, seed: u64) -> Vec<f32> {
    let (dense, sparse) = (random_input(len, seed), sparse_input(len, width, seed));
    (0..len).map(|i| if (i / width).is_multiple_of(2) { dense[i] } else { sparse[i] }).collect()
}

/// Every output as the kernels' contract says: the bias, then one fused multiply-add per input in
/// increasing order (f32::mul_add is exact-then-rounded on every target, in software without FMA).
fn fused_chain_reference(
    linears: &[(HostTensor, HostTensor)],
    input: &[f32],
    batch: usize,
) -> Vec<f32> {
    reference_with(linears, input, batch, |w, x, bias| {
        w.iter().zip(x).fold(bias, |acc, (&w, &x)| x.mul_add(w, acc))
    })
}

#[test]
fn every_isa_matches_the_reference_at_every_batch_size() {
    for (s, dims) in SHAPES.iter().enumerate() {
        let linears = random_mlp(dims, s as u64);
        for isa in supported_isas() {
            let mlp = PackedMlp::new(&linears).with_isa(isa);
            let mut scratch = Scratch::default();
            for batch in [1, 2, 3, 5, 7, 16, 97, 1024] {
                let len = batch * dims[0];
                let inputs = [
                    ("dense", random_input(len, batch as u64)),
                    ("sparse", sparse_input(len, dims[0], batch as u64)),
                    ("mixed", mixed_input(len, dims[0], batch as u64)),
                ];
                for (kind, input) in inputs {
                    let mut out = Vec::new();
                    mlp.forward(&input, batch, &mut scratch, &mut out);
                    assert_close(
                        &out,
                        &reference(&linears, &input, batch),
                        &format!("{} {dims:?} batch {batch}, {kind} input", isa.name()),
                    );
                }
            }
        }
    }
}

#[test]
fn the_fma_kernels_sum_each_output_as_one_fused_chain_bit_for_bit() {
    for (s, dims) in SHAPES.iter().enumerate() {
        let linears = random_mlp(dims, 20 + s as u64);
        for isa in supported_isas() {
            let mlp = PackedMlp::new(&linears).with_isa(isa);
            if !isa.lanes_and_fma().1 {
                continue;
            }
            for batch in [1, 2, 3, 6, 7, 8, 16, 32, 97, 193] {
                let len = batch * dims[0];
                for (kind, input) in [
                    ("dense", random_input(len, batch as u64)),
                    ("mixed", mixed_input(len, dims[0], batch as u64)),
                ] {
                    let mut out = Vec::new();
                    mlp.forward(&input, batch, &mut Scratch::default(), &mut out);
                    let want = fused_chain_reference(&linears, &input, batch);
                    let differ = out.iter().zip(&want).filter(|(g, w)| g != w).count();
                    assert_eq!(differ, 0, "{} {dims:?} batch {batch}, {kind} input: {differ} values differ from the fused chain", isa.name());
                }
            }
        }
    }
}

#[test]
fn threads_agree_with_one_thread_bit_for_bit() {
    let linears = random_mlp(SHAPES[0], 9);
    for isa in supported_isas() {
        let mlp = PackedMlp::new(&linears).with_isa(isa);
        for threads in [2, 3] {
            let mut scratch = Scratch::with_threads(threads);
            assert_eq!(scratch.threads(), threads);
            // every batch to past two chunks (row splits landing on every tile offset), then large
            for batch in (1..=2 * mlp.chunk_rows() + 7).chain([1024]) {
                let input = sparse_input(batch * 94, 94, 100 + batch as u64);
                let (mut one, mut many) = (Vec::new(), Vec::new());
                mlp.forward(&input, batch, &mut Scratch::default(), &mut one);
                mlp.forward(&input, batch, &mut scratch, &mut many);
                assert_eq!(many, one, "{} on {threads} threads, batch {batch}", isa.name());
            }
        }
    }
}

#[test]
fn pieces_are_whole_tiles_cover_the_batch_and_are_not_much_shorter_than_a_chunk() {
    for chunk in [96, 384] {
        for rows in 1..1200 {
            for threads in 2..5 {
                for tile in [1, 3, 6] {
                    let piece = piece_rows(rows, threads, tile, chunk);
                    let case = format!("{rows} rows, {threads} threads, tile {tile}, chunks of {chunk}: pieces of {piece}");
                    assert!(piece > 0 && piece.is_multiple_of(tile), "{case}");
                    assert!(rows.div_ceil(piece) <= 4 * threads, "{case}");
                    assert!(
                        piece >= MIN_PIECE_ROWS.max(chunk / 2).min(rows.div_ceil(threads)),
                        "{case}"
                    );
                }
            }
        }
    }
}

#[test]
fn the_kernel_is_chosen_by_name_and_a_bad_name_is_refused_naming_the_variable() {
    assert_eq!(Isa::from_choice(None), Ok(Isa::best()));
    assert_eq!(Isa::from_choice(Some(" ")), Ok(Isa::best()));
    assert_eq!(Isa::from_choice(Some("portable")), Ok(Isa::Portable));
    for isa in Isa::ALL {
        match isa.is_supported() {
            true => assert_eq!(Isa::from_choice(Some(isa.name())), Ok(isa)),
            false => {
                let e = Isa::from_choice(Some(isa.name())).unwrap_err().to_string();
                assert!(
                    e.starts_with(&format!("{KERNEL_ENV}={}", isa.name()))
                        && e.contains("does not support")
                        && e.contains("portable"),
                    "{e}"
                );
            }
        }
    }
    let e = Isa::from_choice(Some("avx9")).unwrap_err().to_string();
    assert!(
        e.contains(KERNEL_ENV) && e.contains("\"avx9\"") && e.contains("avx512, avx2, portable"),
        "{e}"
    );
}

#[test]
fn a_rows_active_inputs_are_those_not_zero_in_it() {
    #[rustfmt::skip]
    let a: [f32; 4 * 4] = [
        0.0, 1.0, 2.0, 0.0,
        0.0, 0.0, 0.0, -0.0, // none: minus zero is zero
        0.0, 0.0, 0.0, 4.0,
        f32::NAN, 0.0, 0.0, 3.0, // a NaN is not zero and must reach the output
    ];
    let io = reading(&a, 4, 4);
    let mut active = ActiveInputs::default();
    // SAFETY: `a` holds 4 rows of 4 floats.
    unsafe { active.fill(Isa::Portable, &io, 4, true) };
    let listed = |r| match active.row(r) {
        Inputs::Listed(list) => list.to_vec(),
        all => panic!("row {r}: {all:?}, expected a list"),
    };
    assert_eq!(
        (0..4).map(listed).collect::<Vec<_>>(),
        vec![vec![1, 2], vec![], vec![3], vec![0, 3]]
    );
    assert_eq!(active.block_mask(3, 0), Some(0b1001));
    // three of four active: the plain loop
    let dense = [1.0f32, 0.0, 2.0, 3.0];
    let io = reading(&dense, 4, 1);
    // SAFETY: `dense` holds one row of 4 floats.
    unsafe { active.fill(Isa::Portable, &io, 4, true) };
    assert_eq!(active.row(0), Inputs::All(4));
    assert_eq!(active.block_mask(0, 0), None);
}

/// What `ActiveInputs::fill` reads: `rows` row-major rows of `width` values (nothing is written).
fn reading(a: &[f32], width: usize, rows: usize) -> LayerIo {
    assert_eq!(a.len(), width * rows);
    LayerIo {
        a: a.as_ptr(),
        a_strides: Strides::row_major(width),
        rows,
        c: std::ptr::null_mut(),
        c_strides: Strides::row_major(0),
    }
}

#[test]
fn a_rows_active_inputs_come_in_blocks_of_64() {
    // row 0 has inputs 3, 70 and 130 of 140 (mostly zero), row 1 is dense
    let mut a = vec![0.0f32; 2 * 140];
    for k in [3, 70, 130] {
        a[k] = 1.0;
    }
    a[140..].iter_mut().for_each(|v| *v = 2.0);
    let io = reading(&a, 140, 2);
    let mut active = ActiveInputs::default();
    // SAFETY: `a` holds 2 rows of 140 floats.
    unsafe { active.fill(Isa::Portable, &io, 140, false) };
    let blocks: Vec<Option<u64>> = (0..3).map(|b| active.block_mask(0, b)).collect();
    assert_eq!(blocks, vec![Some(1 << 3), Some(1 << (70 - 64)), Some(1 << (130 - 128))]);
    assert!(!active.all_dense());
    assert_eq!((0..3).map(|b| active.block_mask(1, b)).collect::<Vec<_>>(), vec![None, None, None]);
}

#[test]
fn every_isa_finds_the_same_non_zero_inputs() {
    let mut values: Vec<f32> = sparse_input(70, 70, 3);
    values[69] = f32::NAN;
    values[17] = -0.0;
    for width in [1, 15, 16, 17, 40, 64] {
        let want: u64 = (0..width).filter(|&i| values[i] != 0.0).map(|i| 1u64 << i).sum();
        for isa in supported_isas() {
            // SAFETY: `values` holds 70 >= width floats.
            let got = unsafe { nonzero_mask(isa, values.as_ptr(), width) };
            assert_eq!(got, want, "{} width {width}", isa.name());
        }
    }
    // SAFETY: as above.
    assert_eq!(
        unsafe { nonzero_mask(Isa::best(), values.as_ptr().add(6), 64) } >> 63,
        1,
        "a NaN is not zero"
    );
}

#[test]
fn packing_pads_partial_panels_with_zeros() {
    let linears = random_mlp(&[3, 70], 2);
    let layer = PackedLinear::pack(&linears[0].0, &linears[0].1, false);
    assert_eq!((layer.panels, layer.padded_outputs()), (2, 128));
    let w = layer.weights.as_slice();
    assert_eq!(w[(3 + 1) * PANEL + 5], linears[0].0.data[69 * 3 + 1]);
    assert!(w[(3 + 1) * PANEL + 6..(3 + 2) * PANEL].iter().all(|&v| v == 0.0));
    assert_eq!(layer.weights.as_slice().as_ptr() as usize % 64, 0);
}

#[test]
fn an_aligned_buffer_stays_aligned_when_cloned_and_grown() {
    let mut b = AlignedBuf::zeroed(5);
    b.as_mut_slice()[4] = 2.0;
    let c = b.clone();
    assert_eq!(c.as_slice()[4], 2.0);
    assert_eq!(c.as_slice().as_ptr() as usize % 64, 0);
    b.ensure(10_000);
    assert_eq!(b.as_slice().as_ptr() as usize % 64, 0);
    assert_eq!(b.as_slice().len(), 10_000);
}

#[test]
fn one_decode_of_the_default_decoder_is_1_63_mflop() {
    let mlp = PackedMlp::new(&random_mlp(SHAPES[0], 1));
    assert_eq!(2 * mlp.macs_per_row(), 1_633_792);
}

#[test]
fn a_row_does_not_depend_on_the_chunk_it_is_decoded_in() {
    let linears = random_mlp(SHAPES[0], 10);
    for isa in supported_isas() {
        let batch = 2 * LARGE_L2_CHUNK_ROWS + 13;
        let input = sparse_input(batch * 94, 94, 7);
        let decode = |chunk: usize| {
            let mut out = Vec::new();
            PackedMlp::new(&linears).with_isa(isa).with_chunk_rows(chunk).forward(
                &input,
                batch,
                &mut Scratch::default(),
                &mut out,
            );
            out
        };
        let small = decode(CHUNK_ROWS);
        assert_eq!(decode(LARGE_L2_CHUNK_ROWS), small, "{}", isa.name());
        assert_eq!(decode(6), small, "{}", isa.name());
    }
}

#[test]
fn chunks_are_taller_on_cores_with_a_large_l2() {
    assert_eq!(chunk_rows_for_l2(None), CHUNK_ROWS);
    assert_eq!(chunk_rows_for_l2(Some(512 << 10)), CHUNK_ROWS);
    assert_eq!(chunk_rows_for_l2(Some(LARGE_L2_BYTES)), LARGE_L2_CHUNK_ROWS);
    // every chunk height is whole tiles of every kernel
    for isa in Isa::ALL {
        assert!(
            CHUNK_ROWS.is_multiple_of(isa.dense_tile_rows())
                && LARGE_L2_CHUNK_ROWS.is_multiple_of(isa.dense_tile_rows())
        );
    }
}

/// `rows` row-major rows of `width` values laid out as `strides` says, in a buffer just long enough
/// (NaN where no value lies, so that a kernel reading there shows).
fn laid_out(row_major: &[f32], width: usize, rows: usize, strides: Strides) -> AlignedBuf {
    let mut buf = AlignedBuf::zeroed(strides.span(rows, width));
    buf.as_mut_slice().fill(f32::NAN);
    for r in 0..rows {
        for j in 0..width {
            buf.as_mut_slice()[strides.offset(r, j)] = row_major[r * width + j];
        }
    }
    buf
}

#[test]
fn a_layer_reads_and_writes_panel_major_rows_as_it_does_row_major_ones() {
    // what layers hand each other: the rows of each panel one after the other
    for isa in supported_isas() {
        for (inputs, outputs, rows) in [(130, 200, 13), (64, 128, 7), (200, 65, 1), (1024, 114, 20)]
        {
            let linear = &random_mlp(&[inputs, outputs], 11)[0];
            let layer = PackedLinear::pack(&linear.0, &linear.1, true);
            let x = mixed_input(rows * inputs, inputs, 12);
            let padded = layer.padded_outputs();
            let mut by_rows = AlignedBuf::zeroed(rows * padded);
            run_layer(
                isa,
                &layer,
                &x,
                Strides::row_major(inputs),
                rows,
                by_rows.as_mut_slice(),
                Strides::row_major(padded),
            );
            let panel_major = Strides::panel_major(rows);
            let a = laid_out(&x, inputs, rows, panel_major);
            let mut by_panels = AlignedBuf::zeroed(rows * padded);
            run_layer(
                isa,
                &layer,
                a.as_slice(),
                panel_major,
                rows,
                by_panels.as_mut_slice(),
                panel_major,
            );
            for r in 0..rows {
                for j in 0..outputs {
                    let (want, got) = (
                        by_rows.as_slice()[r * padded + j],
                        by_panels.as_slice()[panel_major.offset(r, j)],
                    );
                    assert_eq!(
                        got.to_bits(),
                        want.to_bits(),
                        "{isa:?} {inputs}x{outputs}, {rows} rows: row {r} column {j}"
                    );
                }
            }
        }
    }
}

//! A strided convolution rewritten as a stride-1 convolution on pixel blocks ("space to depth"):
//! the same function of the same parameters, in a shape oneDNN computes faster.
//!
//! A k x k convolution with stride s reads, for output (oy, ox), pixels (s oy + ky, s ox + kx).
//! Cut the image into s x s blocks and stack each block's pixels as channels: pixel
//! (s by + i, s bx + j) of channel c becomes channel (i s + j) C + c of block (by, bx). Write
//! ky = s a + i, kx = s b + j; the output is then a ceil(k / s) x ceil(k / s) convolution with
//! stride 1 over the blocks, whose weights are W'[o, (i s + j) C + c, a, b] = W[o, c, s a + i,
//! s b + j] (zero where s a + i >= k, when s does not divide k). Only the order of the products'
//! summation changes.
//!
//! Why: on a CPU with AVX-512 BF16 but no AMX, oneDNN 3.x computes bf16 weight gradients with
//! its older direct kernel (`jit_bf16:avx512_core_bf16`). On the strided, few-channel shapes
//! (conv1: 3 channels, 8x8, stride 4) that kernel collapsed when the learner shared the cores
//! (7x its forward pass at load ~7); on blocks (48 channels, 2x2, stride 1) it held up 4-6x
//! better. On a quiet machine the two forms measured alike (BENCHMARKS.md, "Throughput and the
//! replay ratio").

use tch::{Kind, Tensor};

/// Blocks per side that a k x k, stride-s convolution with `out` outputs per side reads.
pub fn blocks(k: i64, s: i64, out: i64) -> i64 {
    out + (k + s - 1) / s - 1
}

/// `nhwc` ([B, H, W, C] in memory order, any strides; the u8 wire batch or a channels-last
/// activation permuted to NHWC) as blocks: [B, s*s*C, n, n] in `kind`, channels-last (module
/// docs for the channel order). Rows and columns past s * n are dropped (no output reads them),
/// missing ones are zeros (read only by a padded kernel's zero weights). The image is square.
/// A tensor without gradient goes in one pass (gather and cast in one copy); with one, through
/// differentiable views and a copy.
pub fn blocked_input(nhwc: &Tensor, s: i64, n: i64, kind: Kind) -> Tensor {
    let sz = nhwc.size();
    let (b, c) = (sz[0], sz[3]);
    let used = s * n;
    // A zero-padded kernel (s not dividing k) may read up to s - 1 pixels past the edge, where
    // its weights are zero: pad them with zeros.
    let short = used - sz[1].min(sz[2]);
    let padded;
    let nhwc = if short > 0 {
        padded = nhwc.constant_pad_nd([0, 0, 0, short, 0, short]);
        &padded
    } else {
        nhwc
    };
    let src = nhwc
        .narrow(1, 0, used)
        .narrow(2, 0, used)
        .view([b, n, s, n, s, c])
        .permute([0, 1, 3, 2, 4, 5]);
    let dense = if nhwc.requires_grad() {
        src.to_kind(kind).contiguous()
    } else {
        let mut dst = Tensor::empty([b, n, n, s, s, c], (kind, nhwc.device()));
        dst.copy_(&src);
        dst
    };
    dense.view([b, n, n, s * s * c]).permute([0, 3, 1, 2])
}

/// Weights [O, C, k, k] of a stride-s convolution as those of the same convolution on blocks:
/// [O, s*s*C, kb, kb] with kb = ceil(k / s), channels-last (module docs). Differentiable: the
/// gradient reaches `w` (none for the zero padding).
pub fn blocked_weight(w: &Tensor, s: i64) -> Tensor {
    let sz = w.size();
    let (o, c, k) = (sz[0], sz[1], sz[2]);
    let kb = (k + s - 1) / s;
    let pad = kb * s - k;
    let w = if pad > 0 {
        w.constant_pad_nd([0, pad, 0, pad])
    } else {
        w.shallow_clone()
    };
    w.view([o, c, kb, s, kb, s])
        .permute([0, 2, 4, 3, 5, 1])
        .contiguous()
        .view([o, kb, kb, s * s * c])
        .permute([0, 3, 1, 2])
}

/// The k x k, stride-s convolution of `nhwc` (as in [`blocked_input`]) computed on blocks:
/// the same values as `conv2d` on the NCHW view, returned channels-last [B, O, out, out].
pub fn blocked_conv2d(
    nhwc: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: i64,
    kind: Kind,
) -> Tensor {
    let (side, k) = (nhwc.size()[1], w.size()[2]);
    let out = (side - k) / s + 1;
    let x = blocked_input(nhwc, s, blocks(k, s, out), kind);
    x.conv2d(&blocked_weight(w, s), bias, [1, 1], [0, 0], [1, 1], 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn max_rel_err(got: &Tensor, want: &Tensor) -> f64 {
        let err = (got - want).abs().max().double_value(&[]);
        err / want.abs().max().double_value(&[])
    }

    /// The encoder's three shapes (8x8/4 on the u8 image, 4x4/2 and 3x3/2 on activations,
    /// the last with a zero-padded kernel), each at a side where s divides the read span and
    /// at one where trailing pixels are cut: in f32 the block form matches libtorch's strided
    /// conv to rounding, and so do its gradients to the weights and, for an activation, to
    /// the input.
    #[test]
    fn blocked_conv_is_the_strided_conv() {
        tch::manual_seed(11);
        let f = (Kind::Float, Device::Cpu);
        for (k, s, c, sides) in [
            (8, 4, 3, [128, 37]),
            (4, 2, 32, [31, 30]),
            (3, 2, 64, [14, 15]),
        ] {
            for side in sides {
                let x = if c == 3 {
                    Tensor::randint(256, [2, side, side, c], (Kind::Uint8, Device::Cpu))
                } else {
                    Tensor::randn([2, side, side, c], f).set_requires_grad(true)
                };
                let w = Tensor::randn([16, c, k, k], f).set_requires_grad(true);
                let bias = Tensor::randn([16], f);
                let nchw = x.permute([0, 3, 1, 2]).to_kind(Kind::Float);
                let want = nchw.conv2d(&w, Some(&bias), [s, s], [0, 0], [1, 1], 1);
                let got = blocked_conv2d(&x, &w, Some(&bias), s, Kind::Float);
                assert_eq!(got.size(), want.size(), "k {k} side {side}");
                let e = max_rel_err(&got, &want);
                assert!(e < 1e-5, "k {k} side {side}: values off by {e}");
                // A fixed, uneven output gradient, so a misplaced gradient cannot cancel out.
                let dy = Tensor::randn(want.size(), f);
                let inputs: Vec<&Tensor> = if c == 3 { vec![&w] } else { vec![&w, &x] };
                let g_want =
                    Tensor::run_backward(&[(&want * &dy).sum(Kind::Float)], &inputs, false, false);
                let g_got =
                    Tensor::run_backward(&[(&got * &dy).sum(Kind::Float)], &inputs, false, false);
                for (i, (a, b)) in g_got.iter().zip(&g_want).enumerate() {
                    let e = max_rel_err(a, b);
                    assert!(e < 1e-5, "k {k} side {side}: gradient {i} off by {e}");
                }
            }
        }
    }
}

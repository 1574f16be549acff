// The body of the SIMD SNE+ row (sne_plus_simd.hpp), included once per ISA
// by sne_plus_simd.cpp after it has defined, inside a target region, the
// vector type V, its mask type M, kW lanes and these primitives:
//   ld, st, set1, add, sub, mul, dvd (divide), sq (sqrt),
//   gt, ge, eq, neq (compare -> M), mand, mor (mask and/or), one01 (M -> 1.0/0.0),
//   keep (x where M, +0 elsewhere), none (no lane of M set),
//   store_xyz (interleave 3 vectors into x,y,z triples).
// Each step reproduces the portable code's expression named beside it,
// operation for operation.

// accumulate_line with w = 1 on an all-zero accumulator (the central
// kernel): d(1/z) along before/mid/after, and its weight `def`. The band
// holds cleaned depth (0 or finite > 0), so "valid" is z > 0 alone.
inline void central_line(V zb, V zm, V za, V& acc, V& def) {
  const V zero = set1(0.0f), one = set1(1.0f);
  const V vb = one01(gt(zb, zero)), va = one01(gt(za, zero)), vm = one01(gt(zm, zero));
  const V both = mul(vb, va);
  const V either = sub(add(vb, va), both);
  def = add(both, mul(mul(sub(one, both), vm), either));
  const V lo = add(mul(vb, zb), mul(sub(one, vb), zm));
  const V hi = add(mul(va, za), mul(sub(one, va), zm));
  const V d = dvd(sub(lo, hi), add(mul(lo, hi), sub(one, def)));
  acc = add(zero, mul(one, mul(def, mul(d, sub(one, mul(set1(0.5f), both))))));
  def = add(zero, mul(one, def));
}

// kR: the radius when known at compile time (0: r.radius); kCentral: the
// gradient (central kernel) computed here instead of read from r.gu/gv/ok.
// Per vector of pixels, what the neighbour pass hands to the normal pass.
struct Sums {
  V C, S, g, gu, gv, ok;
};

// Gradient pass of one vector at column u: the inverse-depth gradient and
// its validity, computed (central kernel) or read from r.gu/gv/ok.
template <bool kCentral>
inline void gradient_at(const SnePlusRow& r, std::int64_t u, V zc, Sums& o) {
  const V zero = set1(0.0f);
  const float* c = r.zc + u;
  if (kCentral) {
    // row_gradient, central: both lines, then gw = valid(zc) (wsum_u > 0) (wsum_v > 0).
    V gu, gv, wu, wv;
    central_line(ld(c - 1), zc, ld(c + 1), gu, wu);
    central_line(ld(c - r.stride), zc, ld(c + r.stride), gv, wv);
    const V gw = mul(one01(gt(zc, zero)), one01(mand(gt(wu, zero), gt(wv, zero))));
    o.ok = gw;
    o.gu = mul(gu, gw);
    o.gv = mul(gv, gw);
  } else {
    o.gu = ld(r.gu + u);
    o.gv = ld(r.gv + u);
    o.ok = ld(r.ok + u);
  }
}

// Neighbour pass of one vector at column u: g, p and the sums C, S of every
// neighbour, from the gradient in o.
template <int kR>
inline void sums_at(const SnePlusRow& r, std::int64_t u, V zc, Sums& o) {
  const V zero = set1(0.0f), one = set1(1.0f), minus2 = set1(-2.0f);
  const V fx = set1(r.fx), fy = set1(r.fy), cv = set1(r.cv);
  const int R = kR ? kR : r.radius;
  const std::int64_t st_ = r.stride;
  const float* c = r.zc + u;
  const V gu = o.gu, gv = o.gv;
  // row_sne_plus: g = sqrt(gx gx + gy gy), p = gu cu + gv cv.
  const V gx = mul(fx, gu), gy = mul(fy, gv);
  const V g = sq(add(mul(gx, gx), mul(gy, gy)));
  const V p = add(mul(gu, ld(r.cu + u)), mul(gv, cv));
  // accumulate_neighbour, every neighbour in the same order.
  V C = zero, S = zero;
#pragma GCC unroll 21
  for (int dv = -R; dv <= R; ++dv) {
    const float* row = c + dv * st_;
    const V fdv = set1(static_cast<float>(dv));
#pragma GCC unroll 21
    for (int du = -R; du <= R; ++du) {
      if (du == 0 && dv == 0) continue;
      const V zn = ld(row + du);
      const V dz = sub(zn, zc);
      const V a = mul(g, dz);
      const V nb = add(mul(dz, p), mul(zn, add(mul(gu, set1(static_cast<float>(du))), mul(gv, fdv))));
      const V aa = mul(a, a), bb = mul(nb, nb);
      const V m2 = add(aa, bb);
      const V use = one01(mand(gt(zn, zero), gt(m2, zero)));
      const V inv = dvd(one, add(m2, sub(one, use)));
      C = add(C, mul(use, mul(sub(bb, aa), inv)));
      S = add(S, mul(use, mul(mul(a, nb), inv)));
    }
  }
  o.C = C;
  o.S = mul(S, minus2);
  o.g = g;
}

// Normal pass of one vector: half_angle_normal and normalise_and_orient.
inline void normal_of(const SnePlusRow& r, std::int64_t u, const Sums& in, V& x, V& y, V& z) {
  const V zero = set1(0.0f), one = set1(1.0f), two = set1(2.0f);
  const V fx = set1(r.fx), fy = set1(r.fy), ry = set1(r.ry);
  const V C = in.C, S = in.S, g = in.g;
  // R = |(C, S)|, then half_angle_normal.
  const V Rv = sq(add(mul(C, C), mul(S, S)));
  const V cpos = one01(ge(C, zero));
  const V r0 = one01(eq(Rv, zero));
  V pc = add(mul(cpos, add(Rv, C)), mul(sub(one, cpos), S));
  V ps = add(mul(cpos, S), mul(sub(one, cpos), sub(Rv, C)));
  pc = add(r0, mul(sub(one, r0), pc));
  ps = mul(sub(one, r0), ps);
  const V g0 = one01(eq(g, zero));
  const V ng0 = sub(one, g0);
  const V x0 = mul(ng0, mul(ps, mul(fx, in.gu)));
  const V y0 = mul(ng0, mul(ps, mul(fy, in.gv)));
  const V z0 = add(g0, mul(ng0, mul(pc, g)));
  const V len = sq(add(add(mul(x0, x0), mul(y0, y0)), mul(z0, z0)));
  // normalise_and_orient.
  x = dvd(x0, len), y = dvd(y0, len), z = dvd(z0, len);
  const V s = add(add(mul(x, ld(r.rx + u)), mul(y, ry)), z);
  const V flip = one01(mor(gt(s, zero), mand(eq(s, zero), gt(z, zero))));
  const V sign = sub(one, mul(two, flip));
  x = mul(x, sign);
  y = mul(y, sign);
  z = mul(z, sign);
  const M good = mand(mand(mand(neq(in.ok, zero), eq(sub(x, x), zero)), eq(sub(y, y), zero)),
                      eq(sub(z, z), zero));
  x = add(keep(x, good), zero);
  y = add(keep(y, good), zero);
  z = add(keep(z, good), zero);
}

// kR: the radius when known at compile time (0: r.radius); kCentral: the
// gradient (central kernel) computed here instead of read from r.gu/gv/ok.
// The row goes in chunks of kChunk vectors: the gradient pass of each, the
// neighbour pass of each, then the normal pass of each. One vector's work is a chain of
// dependent operations (square roots and divisions included) longer than
// the out-of-order window can hide; two short loops over independent
// vectors let it overlap the chains of neighbouring vectors.
template <int kR, bool kCentral>
void row_t(const SnePlusRow& r) {
  constexpr int kChunk = 4;
  const V zero = set1(0.0f);
  Sums sums[kChunk];
  bool live[kChunk];
  for (std::int64_t u0 = 0; u0 < r.n; u0 += kChunk * kW) {
    const int nv = static_cast<int>(std::min<std::int64_t>(kChunk, (r.n - u0 + kW - 1) / kW));
    for (int j = 0; j < nv; ++j) {
      const std::int64_t u = u0 + j * kW;
      const V zc = ld(r.zc + u);
      // No valid centre depth in this run: every normal is (0, 0, 0) (ok = 0
      // would clear it), so none is computed. Real depth from a LiDAR scan
      // leaves the top ~45 % of a KITTI frame empty (above the scanner's
      // highest beam): this skips it.
      live[j] = !none(gt(zc, zero));
      if (live[j]) gradient_at<kCentral>(r, u, zc, sums[j]);
    }
    for (int j = 0; j < nv; ++j)
      if (live[j]) sums_at<kR>(r, u0 + j * kW, ld(r.zc + u0 + j * kW), sums[j]);
    for (int j = 0; j < nv; ++j) {
      const std::int64_t u = u0 + j * kW;
      V x = zero, y = zero, z = zero;
      if (live[j]) normal_of(r, u, sums[j], x, y, z);
      // interleave3, straight from the registers: pixels past the row's end
      // go through a buffer instead of the image.
      if (u + kW <= r.n) {
        store_xyz(r.out + 3 * u, x, y, z);
      } else {
        alignas(64) float tmp[3 * kW];
        store_xyz(tmp, x, y, z);
        for (std::int64_t k = 0; k < 3 * (r.n - u); ++k) r.out[3 * u + k] = tmp[k];
      }
    }
  }
}

void row(const SnePlusRow& r) {
  if (r.central) {
    if (r.radius == 1) return row_t<1, true>(r);
    return row_t<0, true>(r);
  }
  if (r.radius == 1) return row_t<1, false>(r);
  return row_t<0, false>(r);
}

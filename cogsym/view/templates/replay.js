// The replay page's script (cogsym.view.replay): reads the run from the JSON block #replay-data and draws
// the arm on a 2-D canvas (each link's triangles moved by its pose, projected, sorted far to near and
// filled: a painter's algorithm, no WebGL) and the plots of the run with a cursor at the slider's time.
// window.cogsymReplay is what tests/test_view.py reads back.
"use strict";
(function () {
  const D = JSON.parse(document.getElementById("replay-data").textContent);

  function bytes(b64) {
    const s = atob(b64);
    const u = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return u.buffer;
  }
  const f32 = (b) => new Float32Array(bytes(b));
  const f64 = (b) => new Float64Array(bytes(b));
  const u32 = (b) => new Uint32Array(bytes(b));
  const $ = (id) => document.getElementById(id);

  const LINK_COLORS = [[223, 227, 234], [204, 211, 222]];
  const SERIES_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                         "#bcbd22", "#17becf"];
  const PATH = "#2563eb", REFERENCE = "#9ca3af", TORQUE = "#c026d3", OBSTACLE = [100, 116, 139];
  const TORQUE_SHARE = D.joints ? D.joints.arrow_share : 0.25;  // the largest |tau_h|'s arrow, of the scene's size

  // ---- the run ------------------------------------------------------------------------------
  const F = D.frames;
  const t = f64(D.t), sample = f64(D.sample);
  const links = D.links.map((l, i) => ({ name: l.name, source: l.source, v: f32(l.vertices), f: u32(l.faces),
                                         color: LINK_COLORS[i % LINK_COLORS.length] }));
  const L = links.length;
  const poses = L ? f32(D.poses) : new Float32Array(0);
  const path = f32(D.path), reference = f32(D.reference);
  const spheres = D.spheres.map((s) => Object.assign({}, s, { pos: f32(s.position), hv: f32(s.h) }));
  const joints = D.joints ? { n: D.joints.n, pos: f32(D.joints.position), axis: f32(D.joints.axis),
                              tau: f32(D.joints.tau_h), scale: D.joints.scale_m_per_Nm } : null;
  const names = D.barriers.names, hard = D.barriers.hard, m = names.length;
  const hF = f32(D.barriers.h), alphaF = f32(D.alpha), tauF = f32(D.tau_h);
  const nTau = F ? tauF.length / F : 0;
  const size = D.bounds.size;
  const centre = [0, 1, 2].map((k) => 0.5 * (D.bounds.lo[k] + D.bounds.hi[k]));

  // ---- the camera ---------------------------------------------------------------------------
  const HOME = D.planar ? { az: -Math.PI / 2, el: 0.1 } : { az: -0.75, el: 0.38 };
  let cam;
  function resetCamera() { cam = { target: centre.slice(), dist: 2.4 * size, az: HOME.az, el: HOME.el, fov: 0.62 }; }
  resetCamera();

  function basis() {
    const ce = Math.cos(cam.el);
    const back = [ce * Math.cos(cam.az), ce * Math.sin(cam.az), Math.sin(cam.el)];
    const eye = [0, 1, 2].map((k) => cam.target[k] + cam.dist * back[k]);
    const f = back.map((v) => -v);
    let r = [f[1] * 1 - f[2] * 0, f[2] * 0 - f[0] * 1, 0];  // f x up, up = +z
    const rn = Math.hypot(r[0], r[1], r[2]) || 1;
    r = r.map((v) => v / rn);
    const u = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
    return { eye, r, u, f };
  }

  // ---- the 3-D scene ------------------------------------------------------------------------
  const scene = $("scene");
  const UNIT = unitSphere(9, 16), UNIT_FACES = UNIT.f.flat();
  let renderCount = 0, pending = false;

  function unitSphere(rings, segs) {
    const v = [[0, 0, 1]];
    for (let i = 1; i < rings; i++) {
      const th = Math.PI * i / rings;
      for (let j = 0; j < segs; j++) {
        const ph = 2 * Math.PI * j / segs;
        v.push([Math.sin(th) * Math.cos(ph), Math.sin(th) * Math.sin(ph), Math.cos(th)]);
      }
    }
    v.push([0, 0, -1]);
    const f = [], last = v.length - 1;
    for (let j = 0; j < segs; j++) {
      const k = (j + 1) % segs;
      f.push([0, 1 + j, 1 + k]);
      for (let i = 0; i < rings - 2; i++) {
        const a = 1 + i * segs, b = 1 + (i + 1) * segs;
        f.push([a + j, b + j, b + k], [a + j, b + k, a + k]);
      }
      const lr = 1 + (rings - 2) * segs;
      f.push([lr + j, last, lr + k]);
    }
    return { v, f };
  }

  function fit(canvas) {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, canvas.clientWidth), h = Math.max(1, canvas.clientHeight);
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr);
      canvas.height = Math.round(h * dpr);
    }
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return [ctx, w, h];
  }

  function hColor(h, hmax) {
    if (!(h >= 0)) return isNaN(h) ? [156, 163, 175] : [220, 38, 38];
    const s = Math.min(1, h / (hmax > 0 ? hmax : 1));
    return [Math.round(245 + (22 - 245) * s), Math.round(158 + (163 - 158) * s), Math.round(11 + (74 - 11) * s)];
  }

  // what the scene draws (the toggles at its top right) and how many primitives of each it drew last
  const SHOW = ["meshes", "spheres", "path", "obstacles"];
  const show = Object.fromEntries(SHOW.map((k) => [k, true]));
  let drawn = Object.fromEntries(SHOW.map((k) => [k, 0]));
  const SPHERE_ALPHA = 0.28;  // translucent, so the meshes they cover stay visible

  function renderScene() {
    pending = false;
    const [ctx, W, H] = fit(scene);
    ctx.clearRect(0, 0, W, H);
    const { eye, r, u, f } = basis();
    const foc = 0.5 * H / Math.tan(0.5 * cam.fov);
    const near = 1e-3 * size;
    const light = [-0.35, 0.55, -0.76];
    const prims = [];
    const cx = (p) => [(p[0] - eye[0]) * r[0] + (p[1] - eye[1]) * r[1] + (p[2] - eye[2]) * r[2],
                       (p[0] - eye[0]) * u[0] + (p[1] - eye[1]) * u[1] + (p[2] - eye[2]) * u[2],
                       (p[0] - eye[0]) * f[0] + (p[1] - eye[1]) * f[1] + (p[2] - eye[2]) * f[2]];
    const sx = (c) => W / 2 + foc * c[0] / c[2], sy = (c) => H / 2 - foc * c[1] / c[2];

    const counts = Object.fromEntries(SHOW.map((k) => [k, 0]));
    function triangles(cam3, faces, color, alpha) {  // cam3: camera coordinates, 3 per vertex
      for (let k = 0; k < faces.length; k += 3) {
        const a = 3 * faces[k], b = 3 * faces[k + 1], c = 3 * faces[k + 2];
        if (cam3[a + 2] < near || cam3[b + 2] < near || cam3[c + 2] < near) continue;
        const e1 = [cam3[b] - cam3[a], cam3[b + 1] - cam3[a + 1], cam3[b + 2] - cam3[a + 2]];
        const e2 = [cam3[c] - cam3[a], cam3[c + 1] - cam3[a + 1], cam3[c + 2] - cam3[a + 2]];
        const n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
        const nn = Math.hypot(n[0], n[1], n[2]) || 1;
        const shade = 0.32 + 0.68 * Math.abs((n[0] * light[0] + n[1] * light[1] + n[2] * light[2]) / nn);
        const pts = [a, b, c].map((i) => [W / 2 + foc * cam3[i] / cam3[i + 2], H / 2 - foc * cam3[i + 1] / cam3[i + 2]]);
        prims.push({ d: (cam3[a + 2] + cam3[b + 2] + cam3[c + 2]) / 3, pts, alpha,
                     color: `rgb(${Math.round(color[0] * shade)},${Math.round(color[1] * shade)},${Math.round(color[2] * shade)})` });
      }
    }
    function segment(p, q, color, width) {
      const a = cx(p), b = cx(q);
      if (a[2] < near || b[2] < near) return;
      prims.push({ d: 0.5 * (a[2] + b[2]), line: [sx(a), sy(a), sx(b), sy(b)], color, width });
    }
    function sphere(c, radius, color, alpha) {
      const cam3 = new Float32Array(3 * UNIT.v.length);
      UNIT.v.forEach((v, i) => cam3.set(cx([c[0] + radius * v[0], c[1] + radius * v[1], c[2] + radius * v[2]]), 3 * i));
      triangles(cam3, UNIT_FACES, color, alpha);
    }

    // the floor (the plane of the planar arm), under everything
    const step = niceStep(size, 6), ext = 0.35 * size;
    ctx.strokeStyle = "#e2e8f0";
    ctx.lineWidth = 1;
    const lo = D.bounds.lo, hi = D.bounds.hi;
    const planeAxes = D.planar ? [0, 2] : [0, 1], fixed = D.planar ? 1 : 2;
    const level = D.planar ? hi[1] + 0.2 * size : Math.min(0, lo[2]);
    for (const [a, b] of [[planeAxes[0], planeAxes[1]], [planeAxes[1], planeAxes[0]]]) {
      for (let v = Math.ceil((lo[a] - ext) / step) * step; v <= hi[a] + ext; v += step) {
        const p = [0, 0, 0], q = [0, 0, 0];
        p[a] = q[a] = v;
        p[b] = lo[b] - ext;
        q[b] = hi[b] + ext;
        p[fixed] = q[fixed] = level;
        const pc = cx(p), qc = cx(q);
        if (pc[2] < near || qc[2] < near) continue;
        ctx.beginPath();
        ctx.moveTo(sx(pc), sy(pc));
        ctx.lineTo(sx(qc), sy(qc));
        ctx.stroke();
      }
    }
    const axis = 0.12 * size;
    segment([0, 0, 0], [axis, 0, 0], "#ef4444", 2);
    segment([0, 0, 0], [0, axis, 0], "#22c55e", 2);
    segment([0, 0, 0], [0, 0, axis], "#3b82f6", 2);

    const i = cur;
    let mark = prims.length;
    for (let li = 0; li < L && show.meshes; li++) {  // the links
      const P = poses.subarray((i * L + li) * 12, (i * L + li + 1) * 12);
      const v = links[li].v, out = new Float32Array(v.length);
      const rows = [r, u, f];
      const M = rows.map((row) => [0, 1, 2].map((c) => row[0] * P[c] + row[1] * P[3 + c] + row[2] * P[6 + c]));
      const o = rows.map((row) => row[0] * (P[9] - eye[0]) + row[1] * (P[10] - eye[1]) + row[2] * (P[11] - eye[2]));
      for (let k = 0; k < v.length; k += 3) {
        for (let c = 0; c < 3; c++) out[k + c] = M[c][0] * v[k] + M[c][1] * v[k + 1] + M[c][2] * v[k + 2] + o[c];
      }
      triangles(out, links[li].f, links[li].color, 1);
    }
    counts.meshes = prims.length - mark;
    mark = prims.length;
    for (const o of show.obstacles ? D.obstacles : []) sphere(o.centre, o.radius, OBSTACLE, 0.4);
    counts.obstacles = prims.length - mark;
    mark = prims.length;
    for (const s of show.spheres ? spheres : []) {
      sphere(Array.from(s.pos.subarray(3 * i, 3 * i + 3)), s.radius, hColor(s.hv[i], s.h_max), SPHERE_ALPHA);
    }
    counts.spheres = prims.length - mark;
    mark = prims.length;
    for (let k = 0; k + 1 < F && show.path; k++) {
      segment(reference.subarray(3 * k, 3 * k + 3), reference.subarray(3 * k + 3, 3 * k + 6), REFERENCE, 1.5);
      if (k < i) segment(path.subarray(3 * k, 3 * k + 3), path.subarray(3 * k + 3, 3 * k + 6), PATH, 2.2);
    }
    counts.path = prims.length - mark;
    drawn = counts;
    if (joints && joints.scale > 0) {  // the human's torque about each joint
      for (let j = 0; j < joints.n; j++) {
        const k = 3 * (i * joints.n + j), tau = joints.tau[i * joints.n + j] * joints.scale;
        if (!(Math.abs(tau) > 1e-4 * size)) continue;
        const p = joints.pos.subarray(k, k + 3);
        if (D.planar) {  // seen face on, an arc about the joint: counter-clockwise for tau_h > 0
          const rho = 0.1 * size, sweep = 1.6 * Math.PI * tau / (TORQUE_SHARE * size), steps = 16;
          let prev = [p[0] + rho, p[1], p[2]];
          for (let s = 1; s <= steps; s++) {
            const phi = sweep * s / steps, next = [p[0] + rho * Math.cos(phi), p[1], p[2] + rho * Math.sin(phi)];
            segment(prev, next, TORQUE, 3);
            prev = next;
          }
        } else {  // tau_h,j e_j along the joint's axis (right-hand rule)
          segment(p, [0, 1, 2].map((c) => p[c] + tau * joints.axis[k + c]), TORQUE, 3);
        }
        if (prims.length && prims[prims.length - 1].color === TORQUE) prims[prims.length - 1].head = true;
      }
    }
    prims.sort((a, b) => b.d - a.d);
    ctx.lineJoin = "round";
    for (const p of prims) {
      if (p.line) {
        const [x1, y1, x2, y2] = p.line;
        ctx.strokeStyle = p.color;
        ctx.lineWidth = p.width;
        ctx.beginPath();
        ctx.moveTo(x1, y1);
        ctx.lineTo(x2, y2);
        ctx.stroke();
        if (p.head) {
          const len = Math.hypot(x2 - x1, y2 - y1) || 1, ux = (x2 - x1) / len, uy = (y2 - y1) / len, s = 7;
          ctx.fillStyle = p.color;
          ctx.beginPath();
          ctx.moveTo(x2 + ux * s, y2 + uy * s);
          ctx.lineTo(x2 - uy * s * 0.6, y2 + ux * s * 0.6);
          ctx.lineTo(x2 + uy * s * 0.6, y2 - ux * s * 0.6);
          ctx.fill();
        }
        continue;
      }
      ctx.globalAlpha = p.alpha;
      ctx.fillStyle = p.color;
      ctx.beginPath();
      ctx.moveTo(p.pts[0][0], p.pts[0][1]);
      ctx.lineTo(p.pts[1][0], p.pts[1][1]);
      ctx.lineTo(p.pts[2][0], p.pts[2][1]);
      ctx.closePath();
      ctx.fill();
      if (p.alpha === 1) {  // the same colour around each triangle hides the seams between them
        ctx.strokeStyle = p.color;
        ctx.lineWidth = 0.6;
        ctx.stroke();
      }
      ctx.globalAlpha = 1;
    }
    ctx.fillStyle = "#334155";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(`t = ${t[i].toFixed(3)} s`, 10, H - 10);
    renderCount++;
  }

  function requestRender() {
    if (!pending) {
      pending = true;
      requestAnimationFrame(renderScene);
    }
  }

  let drag = null;
  scene.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2 };
    scene.setPointerCapture(e.pointerId);
    scene.style.cursor = "grabbing";
  });
  scene.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX;
    drag.y = e.clientY;
    if (drag.pan) {
      const { r, u } = basis(), k = cam.dist * 0.0015;
      for (let c = 0; c < 3; c++) cam.target[c] += (-dx * r[c] + dy * u[c]) * k;
    } else {
      cam.az -= dx * 0.008;
      cam.el = Math.max(-1.5, Math.min(1.5, cam.el + dy * 0.008));
    }
    requestRender();
  });
  const endDrag = () => { drag = null; scene.style.cursor = "grab"; };
  scene.addEventListener("pointerup", endDrag);
  scene.addEventListener("pointercancel", endDrag);
  scene.addEventListener("contextmenu", (e) => e.preventDefault());
  scene.addEventListener("wheel", (e) => {
    e.preventDefault();
    cam.dist *= Math.exp(0.0012 * e.deltaY);
    requestRender();
  }, { passive: false });
  scene.addEventListener("dblclick", () => { resetCamera(); requestRender(); });
  for (const k of SHOW) {
    $(`show-${k}`).addEventListener("change", (e) => { show[k] = e.target.checked; requestRender(); });
  }

  // ---- the plots ----------------------------------------------------------------------------
  const PL = D.plots;
  const pt0 = f64(PL.t0), pt1 = f64(PL.t1), nb = pt0.length;
  const tStart = PL.t_start, tEnd = PL.t_end > PL.t_start ? PL.t_end : PL.t_start + 1;
  const barrierSeries = PL.barriers.map((s, j) => ({ name: s.name, lo: f32(s.min), hi: f32(s.max), scale: s.scale,
                                                     hard: s.hard, color: SERIES_COLORS[j % SERIES_COLORS.length],
                                                     dash: !s.hard }));
  const alphaSeries = PL.alpha.map((s, j) => ({ name: s.name, lo: f32(s.min), hi: f32(s.max), scale: 1,
                                                color: j ? "#64748b" : "#0f766e", dash: !!s.dash }));
  const tauSeries = PL.tau_h.map((s, j) => ({ name: s.name, lo: f32(s.min), hi: f32(s.max), scale: 1,
                                              color: SERIES_COLORS[j % SERIES_COLORS.length] }));
  const violating = f32(PL.violating);
  const MARGIN = { l: 56, r: 10, t: 16, b: 18 };
  const hidden = new Array(m).fill(false);
  const plots = $("plots"), cursor = $("cursor"), view = $("barrier-view");

  function niceStep(span, count) {
    const raw = (span > 0 ? span : 1) / Math.max(1, count);
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const n = raw / mag;
    return (n < 1.5 ? 1 : n < 3 ? 2 : n < 7 ? 5 : 10) * mag;
  }
  function fmt(v) {
    if (!isFinite(v)) return "nan";
    if (v === 0) return "0";
    return Math.abs(v) >= 1e4 || Math.abs(v) < 1e-3 ? v.toExponential(1) : String(+v.toPrecision(3));
  }
  function xOf(tt, W) { return MARGIN.l + (tt - tStart) / (tEnd - tStart) * (W - MARGIN.l - MARGIN.r); }

  function drawPlot(canvas, title, series, opts) {
    const [ctx, W, H] = fit(canvas);
    ctx.clearRect(0, 0, W, H);
    let ymin = Infinity, ymax = -Infinity;
    for (const s of series) {
      for (let b = 0; b < nb; b++) {
        if (isFinite(s.lo[b])) ymin = Math.min(ymin, s.lo[b] / s.scale);
        if (isFinite(s.hi[b])) ymax = Math.max(ymax, s.hi[b] / s.scale);
      }
    }
    if (opts.zero) { ymin = Math.min(ymin, 0); ymax = Math.max(ymax, 0); }
    if (!isFinite(ymin) || !isFinite(ymax)) { ymin = -1; ymax = 1; }
    if (ymax - ymin < 1e-12) { ymin -= 1; ymax += 1; }
    const pad = 0.06 * (ymax - ymin);
    ymin -= pad;
    ymax += pad;
    const yOf = (v) => MARGIN.t + (ymax - v) / (ymax - ymin) * (H - MARGIN.t - MARGIN.b);
    ctx.font = "11px system-ui, sans-serif";
    ctx.lineWidth = 1;
    const ys = niceStep(ymax - ymin, Math.max(2, Math.floor((H - MARGIN.t - MARGIN.b) / 28)));
    for (let v = Math.ceil(ymin / ys) * ys; v <= ymax; v += ys) {
      const y = yOf(v);
      ctx.strokeStyle = "#eef2f7";
      ctx.beginPath();
      ctx.moveTo(MARGIN.l, y);
      ctx.lineTo(W - MARGIN.r, y);
      ctx.stroke();
      ctx.fillStyle = "#6b7280";
      ctx.textAlign = "right";
      ctx.fillText(fmt(Math.abs(v) < ys * 1e-9 ? 0 : v), MARGIN.l - 4, y + 4);
    }
    const xs = niceStep(tEnd - tStart, Math.max(2, Math.floor((W - MARGIN.l - MARGIN.r) / 70)));
    for (let v = Math.ceil(tStart / xs) * xs; v <= tEnd + 1e-9; v += xs) {
      const x = xOf(v, W);
      ctx.strokeStyle = "#eef2f7";
      ctx.beginPath();
      ctx.moveTo(x, MARGIN.t);
      ctx.lineTo(x, H - MARGIN.b);
      ctx.stroke();
      ctx.fillStyle = "#6b7280";
      ctx.textAlign = "center";
      ctx.fillText(fmt(v) + (opts.seconds ? " s" : ""), x, H - 4);
    }
    if (opts.zero) {
      ctx.strokeStyle = "#111827";
      ctx.lineWidth = 1.2;
      ctx.beginPath();
      ctx.moveTo(MARGIN.l, yOf(0));
      ctx.lineTo(W - MARGIN.r, yOf(0));
      ctx.stroke();
    }
    if (opts.violating) {  // where a hard barrier is below 0, at a sample or sub-step
      ctx.fillStyle = "rgba(220, 38, 38, 0.8)";
      for (let b = 0; b < nb; b++) {
        if (opts.violating[b] > 0) {
          const x0 = xOf(pt0[b], W), x1 = Math.max(x0 + 1.5, xOf(pt1[b], W));
          ctx.fillRect(x0, H - MARGIN.b - 4, x1 - x0, 4);
        }
      }
    }
    ctx.save();
    ctx.beginPath();
    ctx.rect(MARGIN.l, MARGIN.t - 1, W - MARGIN.l - MARGIN.r, H - MARGIN.t - MARGIN.b + 2);
    ctx.clip();
    for (const s of series) {
      ctx.strokeStyle = s.color;
      ctx.lineWidth = s.width || 1.4;
      ctx.setLineDash(s.dash ? [5, 3] : []);
      ctx.beginPath();
      let open = false;
      for (let b = 0; b < nb; b++) {
        const lo = s.lo[b], hi = s.hi[b];
        if (!isFinite(lo) || !isFinite(hi)) { open = false; continue; }
        const x = xOf(0.5 * (pt0[b] + pt1[b]), W);
        if (open) ctx.lineTo(x, yOf(lo / s.scale)); else ctx.moveTo(x, yOf(lo / s.scale));
        if (hi !== lo) ctx.lineTo(x, yOf(hi / s.scale));
        open = true;
      }
      ctx.stroke();
    }
    ctx.restore();
    ctx.setLineDash([]);
    ctx.fillStyle = "#374151";
    ctx.textAlign = "left";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(title, MARGIN.l + 4, 12);
    if (opts.legend) {  // one entry per series, after the title on its line
      let x = MARGIN.l + 4 + ctx.measureText(title).width + 14;
      ctx.font = "11px system-ui, sans-serif";
      for (const s of series) {
        ctx.fillStyle = s.color;
        ctx.fillRect(x, 6, 12, 3);
        ctx.fillStyle = "#374151";
        ctx.fillText(s.name, x + 16, 12);
        x += 16 + ctx.measureText(s.name).width + 12;
      }
    }
  }

  // the barriers by kind (obstacles, joint limits, speed, attention): per column the least h_i / max |h_i|
  const KIND_WORDS = { obstacle: "obstacles", joint_limit: "joint limits", velocity: "speed", attention: "attention" };
  const kinds = D.barriers.kinds || names.map(() => "barrier");
  const kindOrder = [...Object.keys(KIND_WORDS), ...new Set(kinds)].filter((k, i, a) => kinds.includes(k) && a.indexOf(k) === i);
  const kindSeries = kindOrder.map((kind, g) => {
    const members = kinds.map((k, j) => (k === kind ? j : -1)).filter((j) => j >= 0);
    const lo = new Float32Array(nb).fill(Infinity), hi = new Float32Array(nb).fill(Infinity);
    for (const j of members) {
      const sj = barrierSeries[j];
      for (let b = 0; b < nb; b++) {
        lo[b] = Math.min(lo[b], sj.lo[b] / sj.scale);
        hi[b] = Math.min(hi[b], sj.hi[b] / sj.scale);
      }
    }
    return { name: `${KIND_WORDS[kind] || kind}${members.length > 1 ? ` (${members.length})` : ""}`, lo, hi,
             scale: 1, color: SERIES_COLORS[g % SERIES_COLORS.length], dash: members.every((j) => !hard[j]) };
  });

  function drawPlots() {
    const which = view.value;
    let title, series, legend = false;
    if (which === "kind") {
      title = "least h_i / max |h_i|:";
      series = kindSeries;
      legend = true;
    } else if (which === "all") {
      title = "barriers h_i / max |h_i| over the run (0: the boundary; dashed: soft)";
      series = barrierSeries.filter((s, j) => !hidden[j]);
    } else {
      const j = names.indexOf(which);
      title = `h of ${which} (${hard[j] ? "hard" : "soft"})`;
      series = [Object.assign({}, barrierSeries[j], { scale: 1 })];
    }
    drawPlot($("plot-h"), title, series, { zero: true, violating, legend });
    drawPlot($("plot-alpha"), "authority alpha (dashed: its target alpha_d)", alphaSeries, {});
    drawPlot($("plot-tau"), "human torque tau_h [N m] per joint", tauSeries, { zero: true, seconds: true });
  }

  let cursorT = NaN;
  function moveCursor() {
    cursorT = t[cur];
    cursor.style.left = `${xOf(cursorT, plots.clientWidth).toFixed(1)}px`;
    cursor.dataset.t = String(cursorT);
  }

  function seekTime(e) {
    const rect = plots.getBoundingClientRect();
    const tt = tStart + (e.clientX - rect.left - MARGIN.l) / (rect.width - MARGIN.l - MARGIN.r) * (tEnd - tStart);
    seek(frameAt(tt));
  }
  let scrubbing = false;
  plots.addEventListener("pointerdown", (e) => { scrubbing = true; plots.setPointerCapture(e.pointerId); seekTime(e); });
  plots.addEventListener("pointermove", (e) => { if (scrubbing) seekTime(e); });
  plots.addEventListener("pointerup", () => { scrubbing = false; });

  // ---- the table of values at the cursor ---------------------------------------------------
  const tbody = document.querySelector("#barrier-table tbody");
  const valueCells = [];
  names.forEach((name, j) => {
    const tr = document.createElement("tr");
    tr.innerHTML = `<td><span class="swatch" style="background:${barrierSeries[j].color}"></span></td>` +
      `<td></td><td>${hard[j] ? "hard" : "soft"}</td><td class="num"></td>`;
    tr.children[1].textContent = `h ${name}`;
    tr.title = "click: hide or show it in the plot";
    tr.addEventListener("click", () => {
      hidden[j] = !hidden[j];
      tr.classList.toggle("off", hidden[j]);
      drawPlots();
    });
    tbody.appendChild(tr);
    valueCells.push([tr, tr.children[3]]);
  });
  function extraRow(label) {
    const tr = document.createElement("tr");
    tr.innerHTML = "<td></td><td></td><td></td><td class=\"num\"></td>";
    tr.children[1].textContent = label;
    tbody.appendChild(tr);
    return tr.children[3];
  }
  const alphaCell = extraRow("alpha (authority)"), tauCell = extraRow("||tau_h|| [N m]");

  function updateTable() {
    for (let j = 0; j < m; j++) {
      const v = hF[cur * m + j];
      valueCells[j][1].textContent = isFinite(v) ? v.toPrecision(4) : "nan";
      valueCells[j][0].classList.toggle("neg", v < 0);
    }
    alphaCell.textContent = alphaF[cur].toPrecision(4);
    let s = 0;
    for (let j = 0; j < nTau; j++) s += tauF[cur * nTau + j] ** 2;
    tauCell.textContent = Math.sqrt(s).toPrecision(4);
  }

  // ---- time: slider, play, jump ------------------------------------------------------------
  const slider = $("slider"), play = $("play"), speed = $("speed"), jump = $("jump"), timeLabel = $("time");
  slider.max = String(Math.max(0, F - 1));
  let cur = 0, playing = false, simTime = t[0], lastWall = 0;

  function frameAt(tt) {  // the last frame at or before tt
    let lo = 0, hi = F - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (t[mid] <= tt) lo = mid; else hi = mid - 1;
    }
    return lo;
  }
  function setFrame(i) {
    cur = Math.max(0, Math.min(F - 1, Math.round(i)));
    slider.value = String(cur);
    timeLabel.textContent = `t = ${t[cur].toFixed(3)} s (sample ${sample[cur]} of ${D.samples})`;
    moveCursor();
    updateTable();
    requestRender();
  }
  function seek(i) {
    setFrame(i);
    simTime = t[cur];
  }
  function tick(now) {
    if (!playing) return;
    simTime += (now - lastWall) / 1000 * parseFloat(speed.value);
    lastWall = now;
    if (simTime >= t[F - 1]) {
      setFrame(F - 1);
      pause();
      return;
    }
    setFrame(frameAt(simTime));
    requestAnimationFrame(tick);
  }
  function start() {
    if (playing || F < 2) return;
    if (cur >= F - 1) seek(0);
    playing = true;
    play.textContent = "Pause";
    lastWall = performance.now();
    requestAnimationFrame(tick);
  }
  function pause() {
    playing = false;
    play.textContent = "Play";
  }
  play.addEventListener("click", () => (playing ? pause() : start()));
  slider.addEventListener("input", () => seek(parseInt(slider.value, 10)));
  document.addEventListener("keydown", (e) => {
    if (e.key === " " && !(e.target instanceof HTMLSelectElement)) {
      e.preventDefault();
      if (playing) pause(); else start();
    }
  });
  for (const j of D.jump) {
    const o = document.createElement("option");
    o.value = String(j.frame);
    o.textContent = j.label;
    jump.appendChild(o);
  }
  jump.addEventListener("change", () => {
    if (jump.value !== "") { pause(); seek(parseInt(jump.value, 10)); }
    jump.value = "";
  });
  const byKind = document.createElement("option");
  byKind.value = "kind";
  byKind.textContent = "by kind, the least of each";
  view.appendChild(byKind);
  const all = document.createElement("option");
  all.value = "all";
  all.textContent = "all, each divided by its largest |h|";
  view.appendChild(all);
  for (const name of names) {
    const o = document.createElement("option");
    o.value = name;
    o.textContent = `${name} as it is`;
    view.appendChild(o);
  }
  view.addEventListener("change", drawPlots);

  // ---- legend and notes --------------------------------------------------------------------
  const legend = $("legend");
  const rows = [[`<span class="swatch" style="background:${PATH}"></span>end-effector path`],
                [`<span class="swatch" style="background:${REFERENCE}"></span>reference`]];
  if (D.obstacles.length) rows.push([`<span class="dot" style="background:rgba(100,116,139,0.5)"></span>obstacle (radius d_safe)`]);
  if (spheres.length) {
    rows.push([`<span class="dot" style="background:linear-gradient(90deg,#dc2626 0 33%,#f59e0b 33% 66%,#16a34a 66%)"></span>` +
               (spheres[0].point ? "guarded points" : "control spheres") + ": h &lt; 0, 0, largest"]);
  }
  if (joints && joints.scale > 0) {
    rows.push([`<span class="swatch" style="background:${TORQUE}"></span>human torque about each joint ` +
               (D.planar ? "(an arc: 0.8 turn at the largest |tau_h|)" : `(${fmt(joints.scale)} m per N m)`)]);
  }
  legend.innerHTML = rows.map((r) => `<div>${r}</div>`).join("");
  const notes = $("notes-list");
  const items = [`The slider steps through ${F} of the run's ${D.samples} samples; the plots show every sample ` +
                 "(each column: the least and the largest value of its samples).", ...D.notes,
                 ...links.map((l) => `${l.name}: ${l.source}`),
                 ...spheres.map((s) => `${s.point ? "point" : "control sphere"} ${s.name} (radius ${fmt(s.radius)} m): ` +
                                       `coloured by the least of ${s.barriers.join(", ")}`)];
  for (const text of items) {
    const li = document.createElement("li");
    li.textContent = text;
    notes.appendChild(li);
  }

  // ---- start -------------------------------------------------------------------------------
  function layout() {
    drawPlots();
    moveCursor();
    requestRender();
  }
  window.addEventListener("resize", layout);
  if (window.ResizeObserver) new ResizeObserver(layout).observe(plots);
  drawPlots();
  seek(0);
  renderScene();

  window.cogsymReplay = {
    frames: F,
    linkNames: links.map((l) => l.name),
    barrierNames: names,
    frame: () => cur,
    sample: () => sample[cur],
    time: () => t[cur],
    seek,
    play: start,
    pause,
    playing: () => playing,
    renders: () => renderCount,
    drawn: () => Object.assign({}, drawn),
    barrierKinds: () => kindSeries.map((s) => s.name),  // the primitives of the last render: meshes, spheres, path, obstacles
    renderNow: renderScene,
    linkTransform(name) {  // the pose drawn at the current frame: R row by row (9), then p (3)
      const li = links.findIndex((l) => l.name === name);
      return li < 0 ? null : Array.from(poses.subarray((cur * L + li) * 12, (cur * L + li + 1) * 12));
    },
    cursorTime: () => cursorT,
    cursorLeft: () => parseFloat(cursor.style.left),
    timeToX: (tt) => xOf(tt, plots.clientWidth),
  };
  document.body.dataset.ready = "true";
})();

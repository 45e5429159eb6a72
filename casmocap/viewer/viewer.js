// casmocap's 3D viewer: the reconstructed skeleton, markers and scene of one trial, frame by frame.
// The page embeds three.js and its OrbitControls (vendored, gzip + base64) and the trial's data
// (JSON, with the per-frame arrays as base64 float32, NaN = nothing to draw). Loaded as a module
// by the page's loader, which passes THREE and OrbitControls. The address's hash sets the start:
// #frame=K (0-based), hide=layer,layer (e.g. proxies,grid), follow=0, play=1.

export function start(THREE, OrbitControls, data, status) {
  const n = data.n_frames;
  const times = data.times;
  const arrays = data.arrays;  // name -> Float32Array, per frame contiguous
  const params = new URLSearchParams(location.hash.replace(/^#/, ""));

  const canvas = document.getElementById("view");
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(data.style.background);
  const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 500);
  camera.up.set(...data.up);
  scene.add(new THREE.AmbientLight(0xffffff, 1.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(3, 6, 4);
  scene.add(sun);

  const colour = (c) => new THREE.Color(c);
  const basic = (c, extra = {}) => new THREE.MeshBasicMaterial({ color: colour(c), ...extra });
  const lambert = (c, opacity) => new THREE.MeshLambertMaterial({
    color: colour(c), transparent: opacity < 1, opacity, depthWrite: opacity >= 1, side: THREE.DoubleSide });
  const sphereGeometry = new THREE.SphereGeometry(1, 16, 12);
  const cylinderGeometry = new THREE.CylinderGeometry(1, 1, 1, 16, 1, true);

  // -- layers ----------------------------------------------------------------------------------
  const layers = {};
  function layer(name) {
    const g = new THREE.Group();
    g.name = name;
    scene.add(g);
    layers[name] = g;
    return g;
  }
  // joints: one small sphere per body origin; bones: a line per joint (parent origin -> child origin)
  const jointLayer = layer("joints");
  const joints = data.bodies.map(() => {
    const m = new THREE.Mesh(sphereGeometry, basic(data.style.joint));
    m.scale.setScalar(data.style.joint_radius);
    jointLayer.add(m);
    return m;
  });
  const boneLayer = layer("bones");
  const bonePositions = new Float32Array(data.segments.length * 6);
  const boneGeometry = new THREE.BufferGeometry();
  boneGeometry.setAttribute("position", new THREE.BufferAttribute(bonePositions, 3));
  boneLayer.add(new THREE.LineSegments(boneGeometry, new THREE.LineBasicMaterial({ color: colour(data.style.bone) })));

  function points(name, count, c, radius) {
    const g = layer(name);
    const list = [];
    for (let i = 0; i < count; i++) {
      const m = new THREE.Mesh(sphereGeometry, basic(c));
      m.scale.setScalar(radius);
      g.add(m);
      list.push(m);
    }
    return list;
  }
  const measured = arrays.measured ? points("markers", data.marker_names.length, data.style.measured, data.style.marker_radius) : [];
  const modelled = arrays.model_markers ? points("model markers", data.marker_names.length, data.style.model_marker, data.style.marker_radius * 0.8) : [];
  let errorGeometry = null;
  if (arrays.measured && arrays.model_markers) {
    errorGeometry = new THREE.BufferGeometry();
    errorGeometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(data.marker_names.length * 6), 3));
    layer("marker errors").add(new THREE.LineSegments(errorGeometry, new THREE.LineBasicMaterial({ color: colour(data.style.error) })));
  }
  // proxies: capsules (a cylinder and two end spheres) placed per frame from their end points
  const proxyLayer = layer("proxies");
  const proxies = data.proxies.map((p) => {
    const mat = lambert(data.style.proxy, 0.35);
    const body = new THREE.Mesh(cylinderGeometry, mat);
    const endA = new THREE.Mesh(sphereGeometry, mat);
    const endB = new THREE.Mesh(sphereGeometry, mat);
    endA.scale.setScalar(p.radius);
    endB.scale.setScalar(p.radius);
    proxyLayer.add(body, endA, endB);
    return { body, endA, endB, radius: p.radius };
  });
  // obstacles: fixed
  const obstacleLayer = layer("obstacles");
  for (const o of data.obstacles) {
    const mat = lambert(data.style.obstacle, 0.55);
    let mesh = null;
    if (o.kind === "mesh" || o.kind === "plane") {
      const g = new THREE.BufferGeometry();
      g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(o.vertices), 3));
      g.setIndex(o.faces);
      g.computeVertexNormals();
      mesh = new THREE.Mesh(g, mat);
    } else if (o.kind === "box") {
      mesh = new THREE.Mesh(new THREE.BoxGeometry(...o.size), mat);
      mesh.position.set(...o.center);
      const r = o.rotation;  // 3x3 row-major: columns are the box axes
      mesh.setRotationFromMatrix(new THREE.Matrix4().set(r[0], r[1], r[2], 0, r[3], r[4], r[5], 0, r[6], r[7], r[8], 0, 0, 0, 0, 1));
    } else if (o.kind === "sphere") {
      mesh = new THREE.Mesh(sphereGeometry, mat);
      mesh.scale.setScalar(o.radius);
      mesh.position.set(...o.center);
    } else if (o.kind === "capsule") {
      mesh = new THREE.Group();
      placeCapsule(mesh, o.a, o.b, o.radius, mat);
    }
    if (mesh) {
      mesh.name = o.name;
      obstacleLayer.add(mesh);
    }
  }
  function placeCapsule(group, a, b, radius, mat) {
    const body = new THREE.Mesh(cylinderGeometry, mat);
    const ea = new THREE.Mesh(sphereGeometry, mat);
    const eb = new THREE.Mesh(sphereGeometry, mat);
    ea.scale.setScalar(radius);
    eb.scale.setScalar(radius);
    group.add(body, ea, eb);
    orientSegment(body, ea, eb, new THREE.Vector3(...a), new THREE.Vector3(...b), radius);
  }
  const yAxis = new THREE.Vector3(0, 1, 0);
  function orientSegment(body, ea, eb, a, b, radius) {
    ea.position.copy(a);
    eb.position.copy(b);
    const d = new THREE.Vector3().subVectors(b, a);
    const length = d.length();
    body.visible = length > 1e-9;
    if (body.visible) {
      body.position.addVectors(a, b).multiplyScalar(0.5);
      body.quaternion.setFromUnitVectors(yAxis, d.divideScalar(length));
      body.scale.set(radius, length, radius);
    }
  }
  // the floor grid, under the motion
  if (data.grid) {
    const grid = new THREE.GridHelper(data.grid.size, Math.round(data.grid.size / data.grid.step), 0x666666, 0x3a3f46);
    grid.position.set(...data.grid.center);
    grid.quaternion.setFromUnitVectors(yAxis, new THREE.Vector3(...data.up));
    layer("grid").add(grid);
  }

  const markerError = new Float64Array(data.marker_names.length);

  // -- frames ----------------------------------------------------------------------------------
  const read = (name, frame, count, k) => {
    const a = arrays[name];
    const o = (frame * count + k) * 3;
    return [a[o], a[o + 1], a[o + 2]];
  };
  const finite = (p) => Number.isFinite(p[0]) && Number.isFinite(p[1]) && Number.isFinite(p[2]);
  let frame = 0;
  function setFrame(k) {
    frame = Math.max(0, Math.min(n - 1, k | 0));
    const nb = data.bodies.length;
    const origins = [];
    for (let b = 0; b < nb; b++) {
      const p = read("origins", frame, nb, b);
      origins.push(p);
      joints[b].visible = finite(p);
      if (joints[b].visible) joints[b].position.set(...p);
    }
    // only the segments with both ends finite are packed and drawn (never drawn through zeros)
    let drawn = 0;
    for (const [i, j] of data.segments) {
      const a = origins[i], b = origins[j];
      if (!(finite(a) && finite(b))) continue;
      bonePositions.set([...a, ...b], drawn * 6);
      drawn += 1;
    }
    boneGeometry.setDrawRange(0, 2 * drawn);
    boneGeometry.attributes.position.needsUpdate = true;
    boneGeometry.computeBoundingSphere();
    const nm = data.marker_names.length;
    const errors = errorGeometry ? errorGeometry.attributes.position.array : null;
    let sq = 0, seen = 0, worst = -1, worstName = "";
    markerError.fill(Number.NaN);
    for (let m = 0; m < nm; m++) {
      const pm = arrays.measured ? read("measured", frame, nm, m) : null;
      const pk = arrays.model_markers ? read("model_markers", frame, nm, m) : null;
      if (pm) { measured[m].visible = finite(pm); if (measured[m].visible) measured[m].position.set(...pm); }
      if (pk) { modelled[m].visible = finite(pk); if (modelled[m].visible) modelled[m].position.set(...pk); }
      if (errors && finite(pm) && finite(pk)) {
        errors.set([...pm, ...pk], seen * 6);
        const e = Math.hypot(pm[0] - pk[0], pm[1] - pk[1], pm[2] - pk[2]);
        markerError[m] = e;
        sq += e * e;
        seen += 1;
        if (e > worst) { worst = e; worstName = data.marker_names[m]; }
      }
    }
    if (errorGeometry) {
      errorGeometry.setDrawRange(0, 2 * seen);
      errorGeometry.attributes.position.needsUpdate = true;
      errorGeometry.computeBoundingSphere();
    }
    const np = proxies.length;
    proxies.forEach((p, k) => {
      const a = read("proxy_a", frame, np, k), b = read("proxy_b", frame, np, k);
      const ok = finite(a) && finite(b);
      p.body.visible = p.endA.visible = p.endB.visible = ok;
      if (ok) orientSegment(p.body, p.endA, p.endB, new THREE.Vector3(...a), new THREE.Vector3(...b), p.radius);
    });
    if (follow.checked) {
      // the camera keeps its offset from the root body, moved with it along the floor
      const r = origins[data.view.root];
      if (finite(r)) {
        const shift = new THREE.Vector3(...r).sub(controls.target);
        shift.projectOnPlane(new THREE.Vector3(...data.up));
        controls.target.add(shift);
        camera.position.add(shift);
        controls.update();
      }
    }
    slider.value = String(frame);
    const parts = [`frame ${frame + 1} / ${n}`, `t = ${times[frame].toFixed(3)} s`];
    if (!origins.some(finite)) parts.push("no posture (non-finite coordinates)");
    if (seen) parts.push(`marker RMS ${(1e3 * Math.sqrt(sq / seen)).toFixed(1)} mm, worst ${worstName} ${(1e3 * worst).toFixed(1)} mm`);
    if (data.flags && data.flags[frame]) parts.push(`flags: ${data.flags[frame]}`);
    info.textContent = parts.join("  ·  ");
    render();
  }

  // -- controls --------------------------------------------------------------------------------
  const slider = document.getElementById("frame");
  const info = document.getElementById("info");
  const play = document.getElementById("play");
  slider.max = String(Math.max(n - 1, 0));
  slider.addEventListener("input", () => setFrame(Number(slider.value)));
  let playing = false, last = null, clock = 0;
  function tick(now) {
    if (!playing) return;
    if (last !== null) clock += (now - last) / 1000;
    last = now;
    let k = frame;
    while (k + 1 < n && times[k + 1] - times[0] <= clock) k++;
    if (k + 1 >= n && times[n - 1] - times[0] <= clock) { k = 0; clock = 0; }
    if (k !== frame) setFrame(k);
    requestAnimationFrame(tick);
  }
  function toggle() {
    playing = !playing;
    play.textContent = playing ? "pause" : "play";
    if (playing) { last = null; clock = times[frame] - times[0]; requestAnimationFrame(tick); }
  }
  play.addEventListener("click", toggle);
  window.addEventListener("keydown", (e) => { if (e.code === "Space") { e.preventDefault(); toggle(); } });
  const toggles = document.getElementById("layers");
  const follow = document.createElement("input");
  follow.type = "checkbox";
  follow.checked = params.get("follow") !== "0";
  const followLabel = document.createElement("label");
  followLabel.append(follow, " follow the body");
  toggles.append(followLabel);
  const hidden = new Set((params.get("hide") || "").split(",").filter(Boolean));
  for (const name of Object.keys(layers)) {
    const label = document.createElement("label");
    const box = document.createElement("input");
    box.type = "checkbox";
    box.checked = !hidden.has(name);
    layers[name].visible = box.checked;
    box.addEventListener("change", () => { layers[name].visible = box.checked; render(); });
    label.append(box, " " + name);
    toggles.append(label);
  }

  // the name under the pointer: a body's origin, a measured or a model marker (with its error)
  const tip = document.getElementById("tip");
  const mm = (e) => Number.isFinite(e) ? `, ${(1e3 * e).toFixed(1)} mm from its pair` : "";
  joints.forEach((m, b) => { m.userData.label = () => `${data.bodies[b]} (body origin)`; });
  measured.forEach((m, k) => { m.userData.label = () => `${data.marker_names[k]} (measured${mm(markerError[k])})`; });
  modelled.forEach((m, k) => { m.userData.label = () => `${data.marker_names[k]} (model${mm(markerError[k])})`; });
  const raycaster = new THREE.Raycaster();
  const pointer = new THREE.Vector2();
  canvas.addEventListener("pointermove", (e) => {
    const r = canvas.getBoundingClientRect();
    pointer.set(((e.clientX - r.left) / r.width) * 2 - 1, -((e.clientY - r.top) / r.height) * 2 + 1);
    raycaster.setFromCamera(pointer, camera);
    const shown = [...joints, ...measured, ...modelled].filter((m) => m.visible && m.parent.visible);
    const hit = raycaster.intersectObjects(shown, false)[0];
    tip.textContent = hit ? hit.object.userData.label() : "";
    tip.style.display = hit ? "block" : "none";
    tip.style.left = `${e.clientX - r.left + 12}px`;
    tip.style.top = `${e.clientY - r.top + 12}px`;
    status.dataset.hover = tip.textContent;
  });

  const controls = new OrbitControls(camera, canvas);
  controls.target.set(...data.view.target);
  camera.position.set(...data.view.eye);
  controls.update();
  controls.addEventListener("change", render);  // the controls update the camera, then this draws
  function resize() {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
    render();
  }
  window.addEventListener("resize", resize);

  // -- rendering and its status (read by tests and by scripts driving the page) -----------------
  function render() {
    renderer.render(scene, camera);
    const w = canvas.clientWidth, h = canvas.clientHeight;
    const screen = data.bodies.map((_, b) => {
      if (!joints[b].visible) return null;
      const v = joints[b].position.clone().project(camera);
      return [Math.round((v.x + 1) / 2 * w), Math.round((1 - v.y) / 2 * h)];
    });
    status.dataset.frame = String(frame);
    status.dataset.joints = JSON.stringify(screen);
    status.dataset.drawn = String(renderer.info.render.calls);
  }
  resize();
  setFrame(Number(params.get("frame") || 0));
  if (params.get("play") === "1") toggle();
  status.dataset.ready = "1";
  return { setFrame, get frame() { return frame; }, layers, render };
}

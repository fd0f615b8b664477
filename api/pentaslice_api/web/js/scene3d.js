// The three.js stage both 3D views share: renderer, Z-up camera, orbit/pan/zoom controls (mouse,
// touch and the arrow keys on the focused canvas), lights, and rendering on demand only: nothing
// is drawn while nothing changes, which keeps a 2-core machine idle.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

export { THREE };

export class Scene3d {
  constructor(canvas, { background = 0xf4f6f8 } = {}) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(background);
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.1, 10_000);
    this.camera.up.set(0, 0, 1);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8f98, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.4);
    sun.position.set(1, -1.5, 2);
    this.scene.add(sun);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.listenToKeyEvents(canvas);
    this.controls.addEventListener("change", () => this.render());
    this.frame = 0;
    this.home = null;
    this.observer = new ResizeObserver(() => this.resize());
    this.observer.observe(canvas.parentElement);
    this.resize();
  }

  resize() {
    const box = this.canvas.parentElement.getBoundingClientRect();
    const width = Math.max(1, Math.floor(box.width));
    const height = Math.max(1, Math.floor(box.height));
    this.renderer.setSize(width, height, false);
    this.camera.aspect = width / height;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  /** Aim at the box [[x, y, z], [x, y, z]] (mm) from the front left, above; remembered for reset(). */
  fit([min, max]) {
    const centre = new THREE.Vector3((min[0] + max[0]) / 2, (min[1] + max[1]) / 2, (min[2] + max[2]) / 2);
    const radius = Math.max(1, 0.5 * Math.hypot(max[0] - min[0], max[1] - min[1], max[2] - min[2]));
    const distance = radius / Math.sin((this.camera.fov * Math.PI) / 360);
    const direction = new THREE.Vector3(-0.55, -1, 0.75).normalize();
    this.home = { centre, position: centre.clone().addScaledVector(direction, distance * 1.05) };
    this.camera.near = Math.max(0.05, distance / 500);
    this.camera.far = distance * 20;
    this.reset();
  }

  reset() {
    if (!this.home) return;
    this.controls.target.copy(this.home.centre);
    this.camera.position.copy(this.home.position);
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.render();
  }

  /** Draw at the next animation frame (several calls in one frame draw once). */
  render() {
    if (this.frame) return;
    this.frame = requestAnimationFrame(() => {
      this.frame = 0;
      this.renderer.render(this.scene, this.camera);
    });
  }

  /** Draw now, and resolve after the frame reached the screen. */
  renderNow() {
    if (this.frame) cancelAnimationFrame(this.frame);
    this.frame = 0;
    this.renderer.render(this.scene, this.camera);
    return new Promise((resolve) => requestAnimationFrame(() => resolve()));
  }

  dispose() {
    if (this.frame) cancelAnimationFrame(this.frame);
    this.observer.disconnect();
    this.controls.dispose();
    this.scene.traverse((object) => {
      if (object.geometry) object.geometry.dispose();
      if (object.material) [].concat(object.material).forEach((m) => m.dispose());
    });
    this.renderer.dispose();
    // Browsers keep only a few WebGL contexts alive: give this one back now, not at garbage collection.
    this.renderer.forceContextLoss();
  }
}

/** A flat grid on z = 0 under the box, every 10 mm, so the part has a bed under it. */
export function bedGrid([min, max]) {
  const size = Math.max(20, Math.ceil(Math.max(max[0] - min[0], max[1] - min[1]) / 10) * 10 + 20);
  const grid = new THREE.GridHelper(size, size / 10, 0xb8bec7, 0xd9dde3);
  grid.rotation.x = Math.PI / 2;
  grid.position.set((min[0] + max[0]) / 2, (min[1] + max[1]) / 2, 0);
  return grid;
}

/** A mesh of STL triangles, each component in its colour (`colourOf(attribute)` -> 0xRRGGBB). */
export function stlMesh(positions, attributes, colourOf, { opacity = 1 } = {}) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(positions, 3));
  const colours = new Float32Array(positions.length);
  const colour = new THREE.Color();
  for (let t = 0; t < attributes.length; t++) {
    colour.setHex(colourOf(attributes[t]));
    for (let o = t * 9; o < t * 9 + 9; o += 3) {
      colours[o] = colour.r;
      colours[o + 1] = colour.g;
      colours[o + 2] = colour.b;
    }
  }
  geometry.setAttribute("color", new THREE.BufferAttribute(colours, 3));
  geometry.computeVertexNormals();
  const material = new THREE.MeshLambertMaterial({
    vertexColors: true,
    transparent: opacity < 1,
    opacity,
    depthWrite: opacity >= 1,
    side: THREE.DoubleSide,
  });
  return new THREE.Mesh(geometry, material);
}

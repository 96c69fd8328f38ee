// The commanded robot in 3D, from the URDF the server serves (`GET /v1/robots/{name}/urdf`),
// with three.js and urdf-loader. The shipped URDFs are kinematics only (no meshes), so
// each link is drawn as a rod from its frame to each child joint, with a ball per joint.

import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import URDFLoader from 'urdf-loader';

export class RobotView {
  /** Throws when WebGL is unavailable; the caller shows that instead of the view. */
  constructor(root) {
    this.root = root;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    root.append(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x1a1a22);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.01, 50);
    this.camera.position.set(1, 0.8, 1);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x444444, 2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.5);
    sun.position.set(2, 4, 3);
    this.scene.add(sun);
    this.scene.add(new THREE.GridHelper(2, 20, 0x555555, 0x333333));
    this.robot = null;
    this.pending = false;
    // Drawn on demand (a new pose, a resize, the user orbiting), at most once per display
    // frame: a continuous loop re-renders an unchanged scene 60 times a second, which on a
    // machine without a GPU (WebGL in software) takes the CPU the camera frames need.
    this.controls.addEventListener('change', () => this.redraw());
    new ResizeObserver(() => this.resize()).observe(root);
    this.resize();
  }

  /** Schedules one render for the next display frame (repeated calls coalesce). */
  redraw() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.renderer.render(this.scene, this.camera);
    });
  }

  resize() {
    const w = this.root.clientWidth || 320, h = this.root.clientHeight || 320;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.redraw();
  }

  /** Replaces the robot with the one `urdf` describes. */
  setUrdf(urdf) {
    if (this.robot) this.scene.remove(this.robot);
    const robot = new URDFLoader().parse(urdf);
    // URDF is z-up, three.js y-up.
    robot.rotation.x = -Math.PI / 2;
    const rod = new THREE.MeshStandardMaterial({ color: 0xff9800, metalness: 0.2, roughness: 0.6 });
    const ball = new THREE.MeshStandardMaterial({ color: 0x90caf9 });
    let reach = 0;
    for (const joint of Object.values(robot.joints)) {
      const link = joint.parent;
      const to = joint.position.clone();
      const length = to.length();
      reach += length;
      if (link && length > 1e-6) {
        const mesh = new THREE.Mesh(new THREE.CylinderGeometry(0.012, 0.012, length, 12), rod);
        mesh.position.copy(to.clone().multiplyScalar(0.5));
        mesh.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), to.clone().normalize());
        link.add(mesh);
      }
      joint.add(new THREE.Mesh(new THREE.SphereGeometry(0.02, 16, 12), ball));
    }
    this.scene.add(robot);
    this.robot = robot;
    // Frame the arm: its reach sets the camera distance.
    const d = Math.max(0.3, reach) * 1.6;
    this.camera.position.set(d * 0.8, d * 0.6, d * 0.8);
    this.controls.target.set(0, Math.max(0.1, reach) * 0.4, 0);
    this.controls.update();
    this.redraw();
  }

  /** Poses the robot: `positions[i]` for `names[i]`. */
  show(names, positions) {
    if (!this.robot) return;
    names.forEach((n, i) => {
      const j = this.robot.joints[n];
      if (j && Number.isFinite(positions[i])) j.setJointValue(positions[i]);
    });
    this.redraw();
  }
}

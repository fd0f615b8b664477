// The upload page's look at the picked STL, turned as it will be and standing on the bed (z = 0).

import { bedGrid, Scene3d, stlMesh, THREE } from "./scene3d.js";

export class OrientView {
  constructor(canvas) {
    this.stage = new Scene3d(canvas);
    this.group = new THREE.Group();
    this.stage.scene.add(this.group);
  }

  /** Show `parsed` ({positions, attributes} from parseStl) dropped onto the bed, centred on the origin. */
  show({ positions, attributes }) {
    for (const child of [...this.group.children]) {
      this.group.remove(child);
      child.geometry?.dispose();
      child.material?.dispose();
    }
    const min = [Infinity, Infinity, Infinity];
    const max = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < positions.length; i += 3) {
      for (let k = 0; k < 3; k++) {
        min[k] = Math.min(min[k], positions[i + k]);
        max[k] = Math.max(max[k], positions[i + k]);
      }
    }
    const shift = [-(min[0] + max[0]) / 2, -(min[1] + max[1]) / 2, -min[2]];
    for (let i = 0; i < positions.length; i += 3) for (let k = 0; k < 3; k++) positions[i + k] += shift[k];
    const box = [
      [min[0] + shift[0], min[1] + shift[1], 0],
      [max[0] + shift[0], max[1] + shift[1], max[2] + shift[2]],
    ];
    this.group.add(stlMesh(positions, attributes, () => 0x4f8fd8));
    this.group.add(bedGrid(box));
    this.stage.fit(box);
  }

  dispose() {
    this.stage.dispose();
  }
}

// Control points of the server presets (config/tf/*.json), so that the transfer-function
// editor can show a preset and start editing from it: `opened` names the presets but
// does not carry their points. Each entry: points [[x, r, g, b, a], ...], optional
// domain (store units; default the dataset value range). tests/browser/viewer.test.mjs
// checks that these equal config/tf; a preset missing here is shown as a grey ramp.

export const PRESET_POINTS = {
  'bone': {
    points: [
      [0,0,0,0,0],
      [0.35,0.8,0.5,0.4,0],
      [0.5,0.9,0.7,0.55,0.2],
      [1,1,1,1,0.8],
    ],
  },
  'cloud': {
    points: [
      [0,0,0,0,0],
      [0.02,0.55,0.65,1,0],
      [0.3,0.8,0.9,1,0.1],
      [1,1,1,1,0.4],
    ],
  },
  'grayscale': {
    points: [
      [0,0,0,0,0],
      [1,1,1,1,0.08],
    ],
  },
  'shepp-logan': {
    points: [
      [0,0,0,0,0],
      [0.12,0.2,0.2,0.6,0],
      [0.2,0.3,0.4,0.9,0.02],
      [0.3,1,0.5,0.2,0.15],
      [0.6,1,0.9,0.5,0.05],
      [1,1,1,0.95,0.12],
    ],
  },
  'vtk-mri': {
    domain: [0,255],
    points: [
      [0,0,0,0,0],
      [0.17647058823529413,0.25,0.25,0.25,0],
      [0.3137254901960784,0.5222222222222223,0.5222222222222223,0.5222222222222223,0.05],
      [0.35294117647058826,0.6,0.6,0.6,0.11666666666666667],
      [0.43137254901960786,0.8,0.8,0.8,0.25],
      [0.5098039215686274,1,1,1,0.6],
      [1,1,1,1,0.6],
    ],
  },
};

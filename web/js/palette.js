/** Colours that a colour-blind reader tells apart (Okabe and Ito's palette), and the event markers' styles. */

export const OKABE_ITO = {
  orange: "#E69F00", skyBlue: "#56B4E9", green: "#009E73", yellow: "#F0E442", blue: "#0072B2",
  vermillion: "#D55E00", purple: "#CC79A7", grey: "#BBBBBB",
};

/** Series colours in the order a chart's signals get them (each also has its own dash pattern). */
export const SERIES_COLOURS = [OKABE_ITO.skyBlue, OKABE_ITO.orange, OKABE_ITO.green, OKABE_ITO.yellow,
  OKABE_ITO.purple, OKABE_ITO.vermillion, OKABE_ITO.blue];

/** How each event kind is marked on the time axis (a label as well as a colour; higher layers on top,
 * and their labels first). */
export const MARKER_STYLES = {
  shift: { colour: OKABE_ITO.grey, dash: [], width: 1, label: "", tick: true, layer: 0 },
  dtc_cleared: { colour: OKABE_ITO.yellow, dash: [4, 3], width: 1, label: "", layer: 1 },
  dtc_set: { colour: OKABE_ITO.yellow, dash: [], width: 1, label: "DTC", layer: 2 },
  param: { colour: OKABE_ITO.skyBlue, dash: [2, 2], width: 2, label: "param", layer: 3 },
  snapshot: { colour: OKABE_ITO.purple, dash: [2, 2], width: 2, label: "snap", layer: 3 },
  restore: { colour: OKABE_ITO.purple, dash: [], width: 2, label: "restore", layer: 3 },
  fault_off: { colour: OKABE_ITO.vermillion, dash: [4, 3], width: 2, label: "fault off", layer: 4 },
  fault_on: { colour: OKABE_ITO.vermillion, dash: [], width: 2, label: "fault", layer: 4 },
};

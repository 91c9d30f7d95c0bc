"""Figure renderers of the demo, the README and the benchmark (Workbench renders tiled into PNGs);
tools, not part of the add-on."""

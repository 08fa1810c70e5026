"""The linear volume mesh: prism boundary layer, TetGen core, the checks, cell measures and boundary faces, cell blocks."""

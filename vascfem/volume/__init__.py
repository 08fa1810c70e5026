"""The linear volume mesh: prism boundary layer, TetGen or HXT core, the checks, cell measures and boundary faces, cell blocks."""

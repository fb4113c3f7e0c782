"""Small utilities every part of rh5opt uses: errors (:mod:`.errors`: the package's error
types and messages), fallbacks (:mod:`.fallbacks`: the warning every slower path raises),
interrupts (:mod:`.interrupts`), lazy imports (:mod:`.lazy`), atomic output files
(:mod:`.atomic`) and JSON output (:mod:`.json_output`)."""

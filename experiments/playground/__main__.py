from experiments.playground import main

raise SystemExit(main())

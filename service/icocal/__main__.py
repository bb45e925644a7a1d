from icocal.cli import main

raise SystemExit(main())

from neurehab.cli import main

raise SystemExit(main())

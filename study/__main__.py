from study.cli import main
from study.world.interrupts import exit_process

exit_process(main())

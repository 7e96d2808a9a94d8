"""The part as it will be made: the material it is printed in (``materials``) and the printer
and orientation that make it (``printers``). Both are part of a request, like the module size:
``Options.material`` and ``Options.printer`` name them, and every stage reads them from here."""

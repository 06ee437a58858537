/*
 * A fake Linux GPIO character device for tests, loaded with LD_PRELOAD.
 * Written for halfstep (MIT licence).
 *
 * It makes /dev/gpiochip0 .. /dev/gpiochip<N-1> exist for the process that
 * loads it (N from HALFSTEP_SHIM_CHIPS, default 1; HALFSTEP_SHIM_LINES lines
 * each, default 64, named GPIO0, GPIO1, ...), and logs every change of a
 * line's value, with a CLOCK_MONOTONIC time stamp, to the file named by
 * HALFSTEP_SHIM_LOG, one line each:
 *
 *     <ns> <chip> <offset> <value>
 *
 * What it answers, from the kernel's uAPI (linux/gpio.h):
 * - v1, as Klipper's Linux MCU uses it: GPIO_GET_CHIPINFO_IOCTL,
 *   GPIO_GET_LINEHANDLE_IOCTL (one or more output lines), then
 *   GPIOHANDLE_SET_LINE_VALUES_IOCTL / GPIOHANDLE_GET_LINE_VALUES_IOCTL;
 * - v2, as libgpiod 2 uses it: GPIO_V2_GET_LINEINFO_IOCTL,
 *   GPIO_V2_GET_LINE_IOCTL (initial output values from the config's
 *   attributes), GPIO_V2_LINE_SET_VALUES_IOCTL, GPIO_V2_LINE_GET_VALUES_IOCTL,
 *   GPIO_V2_LINE_SET_CONFIG_IOCTL;
 * - what libgpiod checks first: the chip is a character device (lstat,
 *   stat) whose /sys/dev/char/<major>:<minor>/subsystem resolves to
 *   /sys/bus/gpio (realpath); access() for Klipper.
 *
 * Descriptors it hands out are real ones (of /dev/null), so close, fcntl
 * and poll behave; it forgets them on close.
 *
 * A homing switch, for tests of endstops: HALFSTEP_SHIM_SWITCH set to
 * "<input>,<step>,<dir>,<at>,<pressed>" (line offsets on chip 0) wires a
 * switch to line <input> that is pressed while the position counted on the
 * <step> line (each rising edge: +1 with <dir> high, -1 with it low, from 0)
 * is <at> or below; it then reads <pressed> (0 or 1), and the other value
 * when released. Its changes are logged like any line's.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <linux/gpio.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/stat.h>
#include <sys/sysmacros.h>
#include <time.h>
#include <unistd.h>

#define MAX_FDS 4096
#define MAX_CHIPS 9
#define MAX_LINES 512
#define SHIM_MAJOR 254

enum kind { NONE = 0, CHIP, HANDLE };

struct fdinfo {
	enum kind kind;
	int chip;
	int nlines;
	unsigned offsets[GPIO_V2_LINES_MAX];
};

static struct fdinfo fds[MAX_FDS];
static unsigned char values[MAX_CHIPS][MAX_LINES];
static int chips = 1, lines = 64, log_fd = -1, ready;
/* The switch (HALFSTEP_SHIM_SWITCH): its lines, where it is, the position. */
static int sw_input = -1, sw_step = -1, sw_dir = -1, sw_pressed = 0;
static long sw_at = 0, sw_position = 0;
static void switch_update(void);
static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;

static int (*real_open)(const char *, int, ...);
static int (*real_openat)(int, const char *, int, ...);
static int (*real_close)(int);
static int (*real_ioctl)(int, unsigned long, ...);
static int (*real_access)(const char *, int);
static char *(*real_realpath)(const char *, char *);
static int (*real_xstat)(int, const char *, struct stat *);
static int (*real_lxstat)(int, const char *, struct stat *);
static int (*real_stat)(const char *, struct stat *);
static int (*real_lstat)(const char *, struct stat *);

static void setup(void)
{
	if (ready)
		return;
	real_open = dlsym(RTLD_NEXT, "open");
	real_openat = dlsym(RTLD_NEXT, "openat");
	real_close = dlsym(RTLD_NEXT, "close");
	real_ioctl = dlsym(RTLD_NEXT, "ioctl");
	real_access = dlsym(RTLD_NEXT, "access");
	real_realpath = dlsym(RTLD_NEXT, "realpath");
	real_xstat = dlsym(RTLD_NEXT, "__xstat");
	real_lxstat = dlsym(RTLD_NEXT, "__lxstat");
	real_stat = dlsym(RTLD_NEXT, "stat");
	real_lstat = dlsym(RTLD_NEXT, "lstat");
	const char *env = getenv("HALFSTEP_SHIM_CHIPS");
	if (env && atoi(env) > 0 && atoi(env) <= MAX_CHIPS)
		chips = atoi(env);
	env = getenv("HALFSTEP_SHIM_LINES");
	if (env && atoi(env) > 0 && atoi(env) <= MAX_LINES)
		lines = atoi(env);
	env = getenv("HALFSTEP_SHIM_LOG");
	if (env && *env)
		log_fd = real_open(env, O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
	ready = 1;
	env = getenv("HALFSTEP_SHIM_SWITCH");
	int input, step, dir, pressed;
	long at;
	if (env && sscanf(env, "%d,%d,%d,%ld,%d", &input, &step, &dir, &at, &pressed) == 5 &&
	    input >= 0 && input < lines && step >= 0 && step < lines && dir >= 0 && dir < lines) {
		sw_input = input;
		sw_step = step;
		sw_dir = dir;
		sw_at = at;
		sw_pressed = !!pressed;
		switch_update();
	}
}

static void record(int chip, unsigned offset, int value);
static void write_log(int chip, unsigned offset, int value);

/* The switch's line, as the position sets it. */
static void switch_update(void)
{
	if (sw_input < 0)
		return;
	int pressed = sw_position <= sw_at;
	record(0, sw_input, pressed ? sw_pressed : !sw_pressed);
}

/* The chip number of "/dev/gpiochipN", or -1. */
static int chip_of(const char *path)
{
	if (!path || strncmp(path, "/dev/gpiochip", 13) != 0)
		return -1;
	char *end;
	long n = strtol(path + 13, &end, 10);
	if (end == path + 13 || *end || n < 0 || n >= chips)
		return -1;
	return (int)n;
}

static void record(int chip, unsigned offset, int value)
{
	value = !!value;
	if (offset >= MAX_LINES || values[chip][offset] == value + 1)
		return;
	int rising = value && values[chip][offset] != 2;
	values[chip][offset] = value + 1; /* 0: never set */
	write_log(chip, offset, value);
	if (chip == 0 && (int)offset == sw_step && rising) {
		/* The switch moves after the edge that moved the motor (logged first). */
		sw_position += values[0][sw_dir] == 2 ? 1 : -1;
		switch_update();
	}
}

static void write_log(int chip, unsigned offset, int value)
{
	if (log_fd < 0)
		return;
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	char line[96];
	int n = snprintf(line, sizeof(line), "%lld %d %u %d\n",
			 (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec, chip, offset, value);
	if (write(log_fd, line, n) < 0)
		return;
}

static int new_fd(enum kind kind, int chip)
{
	int fd = real_open("/dev/null", O_RDWR | O_CLOEXEC);
	if (fd < 0)
		return -1;
	if (fd >= MAX_FDS) {
		real_close(fd);
		errno = EMFILE;
		return -1;
	}
	memset(&fds[fd], 0, sizeof(fds[fd]));
	fds[fd].kind = kind;
	fds[fd].chip = chip;
	return fd;
}

static void fake_stat(int chip, struct stat *st)
{
	memset(st, 0, sizeof(*st));
	st->st_mode = S_IFCHR | 0660;
	st->st_rdev = makedev(SHIM_MAJOR, chip);
	st->st_nlink = 1;
	st->st_blksize = 4096;
}

/* -- files ------------------------------------------------------------------ */

static int open_common(const char *path)
{
	int chip = chip_of(path);
	if (chip < 0)
		return -2;
	pthread_mutex_lock(&lock);
	int fd = new_fd(CHIP, chip);
	pthread_mutex_unlock(&lock);
	return fd;
}

int open(const char *path, int flags, ...)
{
	setup();
	int fd = open_common(path);
	if (fd != -2)
		return fd;
	va_list ap;
	va_start(ap, flags);
	mode_t mode = (flags & (O_CREAT | O_TMPFILE)) ? va_arg(ap, mode_t) : 0;
	va_end(ap);
	return real_open(path, flags, mode);
}

int open64(const char *path, int flags, ...) __attribute__((alias("open")));

int openat(int dirfd, const char *path, int flags, ...)
{
	setup();
	int fd = open_common(path);
	if (fd != -2)
		return fd;
	va_list ap;
	va_start(ap, flags);
	mode_t mode = (flags & (O_CREAT | O_TMPFILE)) ? va_arg(ap, mode_t) : 0;
	va_end(ap);
	return real_openat(dirfd, path, flags, mode);
}

int close(int fd)
{
	setup();
	if (fd >= 0 && fd < MAX_FDS) {
		pthread_mutex_lock(&lock);
		fds[fd].kind = NONE;
		pthread_mutex_unlock(&lock);
	}
	return real_close(fd);
}

int access(const char *path, int mode)
{
	setup();
	if (chip_of(path) >= 0)
		return 0;
	return real_access(path, mode);
}

char *realpath(const char *path, char *resolved)
{
	setup();
	unsigned major_, minor_;
	if (path && sscanf(path, "/sys/dev/char/%u:%u/subsystem", &major_, &minor_) == 2 &&
	    major_ == SHIM_MAJOR && (int)minor_ < chips) {
		const char *target = "/sys/bus/gpio";
		if (!resolved)
			return strdup(target);
		strcpy(resolved, target);
		return resolved;
	}
	if (chip_of(path) >= 0) {
		if (!resolved)
			return strdup(path);
		strcpy(resolved, path);
		return resolved;
	}
	return real_realpath(path, resolved);
}

int __xstat(int ver, const char *path, struct stat *st)
{
	setup();
	int chip = chip_of(path);
	if (chip >= 0) {
		fake_stat(chip, st);
		return 0;
	}
	return real_xstat(ver, path, st);
}

int __lxstat(int ver, const char *path, struct stat *st)
{
	setup();
	int chip = chip_of(path);
	if (chip >= 0) {
		fake_stat(chip, st);
		return 0;
	}
	return real_lxstat(ver, path, st);
}

int stat(const char *path, struct stat *st)
{
	setup();
	int chip = chip_of(path);
	if (chip >= 0) {
		fake_stat(chip, st);
		return 0;
	}
	return real_stat(path, st);
}

int lstat(const char *path, struct stat *st)
{
	setup();
	int chip = chip_of(path);
	if (chip >= 0) {
		fake_stat(chip, st);
		return 0;
	}
	return real_lstat(path, st);
}

/* -- the chip ----------------------------------------------------------------- */

static void line_name(char *out, unsigned offset)
{
	snprintf(out, GPIO_MAX_NAME_SIZE, "GPIO%u", offset);
}

static int unknown(unsigned long request)
{
	if (getenv("HALFSTEP_SHIM_DEBUG"))
		fprintf(stderr, "gpiochip shim: ioctl 0x%lx not emulated\n", request);
	errno = ENOTTY;
	return -1;
}

/* EINVAL for an offset past the chip's lines (every request checks its offsets). */
static int no_such_line(unsigned offset)
{
	if (offset < (unsigned)lines)
		return 0;
	errno = EINVAL;
	return -1;
}

/*
 * A handle on `count` lines of `chip` (the v1 and the v2 line requests alike):
 * EINVAL for no lines, more than `most`, or an offset past the chip's lines.
 */
static int new_handle(int chip, const unsigned *offsets, unsigned count, unsigned most)
{
	if (count == 0 || count > most) {
		errno = EINVAL;
		return -1;
	}
	for (unsigned i = 0; i < count; i++)
		if (no_such_line(offsets[i]))
			return -1;
	int fd = new_fd(HANDLE, chip);
	if (fd < 0)
		return -1;
	fds[fd].nlines = count;
	for (unsigned i = 0; i < count; i++)
		fds[fd].offsets[i] = offsets[i];
	return fd;
}

static int chip_ioctl(struct fdinfo *info, unsigned long request, void *arg)
{
	if (request == GPIO_GET_CHIPINFO_IOCTL) {
		struct gpiochip_info *ci = arg;
		memset(ci, 0, sizeof(*ci));
		snprintf(ci->name, sizeof(ci->name), "gpiochip%d", info->chip);
		snprintf(ci->label, sizeof(ci->label), "halfstep-shim");
		ci->lines = lines;
		return 0;
	}
	if (request == GPIO_V2_GET_LINEINFO_IOCTL) {
		struct gpio_v2_line_info *li = arg;
		unsigned offset = li->offset;
		if (no_such_line(offset))
			return -1;
		memset(li, 0, sizeof(*li));
		li->offset = offset;
		line_name(li->name, offset);
		return 0;
	}
	if (request == GPIO_GET_LINEINFO_IOCTL) {
		struct gpioline_info *li = arg;
		unsigned offset = li->line_offset;
		if (no_such_line(offset))
			return -1;
		memset(li, 0, sizeof(*li));
		li->line_offset = offset;
		line_name(li->name, offset);
		return 0;
	}
	if (request == GPIO_GET_LINEHANDLE_IOCTL) {
		struct gpiohandle_request *hr = arg;
		int fd = new_handle(info->chip, hr->lineoffsets, hr->lines, GPIOHANDLES_MAX);
		if (fd < 0)
			return -1;
		if (hr->flags & GPIOHANDLE_REQUEST_OUTPUT)
			for (unsigned i = 0; i < hr->lines; i++)
				record(info->chip, hr->lineoffsets[i], hr->default_values[i]);
		hr->fd = fd;
		return 0;
	}
	if (request == GPIO_V2_GET_LINE_IOCTL) {
		struct gpio_v2_line_request *lr = arg;
		int fd = new_handle(info->chip, lr->offsets, lr->num_lines, GPIO_V2_LINES_MAX);
		if (fd < 0)
			return -1;
		for (unsigned a = 0; a < lr->config.num_attrs && a < GPIO_V2_LINE_NUM_ATTRS_MAX; a++) {
			struct gpio_v2_line_config_attribute *ca = &lr->config.attrs[a];
			if (ca->attr.id != GPIO_V2_LINE_ATTR_ID_OUTPUT_VALUES)
				continue;
			for (unsigned i = 0; i < lr->num_lines; i++)
				if (ca->mask & (1ULL << i))
					record(info->chip, lr->offsets[i], (ca->attr.values >> i) & 1);
		}
		lr->fd = fd;
		return 0;
	}
	return unknown(request);
}

static int handle_ioctl(struct fdinfo *info, unsigned long request, void *arg)
{
	if (request == GPIOHANDLE_SET_LINE_VALUES_IOCTL) {
		struct gpiohandle_data *d = arg;
		for (int i = 0; i < info->nlines; i++)
			record(info->chip, info->offsets[i], d->values[i]);
		return 0;
	}
	if (request == GPIOHANDLE_GET_LINE_VALUES_IOCTL) {
		struct gpiohandle_data *d = arg;
		for (int i = 0; i < info->nlines; i++) {
			int v = values[info->chip][info->offsets[i]];
			d->values[i] = v ? v - 1 : 0;
		}
		return 0;
	}
	if (request == GPIO_V2_LINE_SET_VALUES_IOCTL) {
		struct gpio_v2_line_values *v = arg;
		for (int i = 0; i < info->nlines; i++)
			if (v->mask & (1ULL << i))
				record(info->chip, info->offsets[i], (v->bits >> i) & 1);
		return 0;
	}
	if (request == GPIO_V2_LINE_GET_VALUES_IOCTL) {
		struct gpio_v2_line_values *v = arg;
		__u64 bits = 0;
		for (int i = 0; i < info->nlines; i++) {
			int value = values[info->chip][info->offsets[i]];
			if ((v->mask & (1ULL << i)) && value == 2)
				bits |= 1ULL << i;
		}
		v->bits = bits;
		return 0;
	}
	if (request == GPIO_V2_LINE_SET_CONFIG_IOCTL)
		return 0;
	return unknown(request);
}

int ioctl(int fd, unsigned long request, ...)
{
	setup();
	va_list ap;
	va_start(ap, request);
	void *arg = va_arg(ap, void *);
	va_end(ap);
	if (fd >= 0 && fd < MAX_FDS && fds[fd].kind != NONE) {
		/* Request numbers are 32 bits; a caller passing an int sign-extends them. */
		request &= 0xffffffffUL;
		pthread_mutex_lock(&lock);
		struct fdinfo *info = &fds[fd];
		int ret = info->kind == CHIP ? chip_ioctl(info, request, arg)
					     : handle_ioctl(info, request, arg);
		pthread_mutex_unlock(&lock);
		return ret;
	}
	return real_ioctl(fd, request, arg);
}
